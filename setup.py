"""Package discovery for setuptools (the rest of the metadata is in pyproject.toml).

The checkout's ``config/`` is the one source of the embedded defaults (model.toml, live.toml,
rig.toml, arkit_map.toml, mappings/). A built wheel ships it as the data-only package
``nsa._config``, so an installed nsa reads the same files a clone does (``nsa.paths.CONFIG_DIR``).
pyproject.toml cannot map a folder outside the package tree, hence this file.
"""

from setuptools import find_namespace_packages, setup

CONFIG_PACKAGES = {"nsa._config": "config", "nsa._config.mappings": "config/mappings"}

setup(
    # namespace packages too (as pyproject's find did): sim.assets.face_rig holds only data, and
    # leaving it out makes setuptools warn "Package would be ignored" on every install
    packages=find_namespace_packages(include=["nsa*", "robot*", "sim*"]) + list(CONFIG_PACKAGES),
    package_dir=CONFIG_PACKAGES,
    package_data={"nsa._config": ["*.toml"], "nsa._config.mappings": ["*.toml"],
                  "sim": ["assets/face_rig/*", "assets/face_rig/**/*"]},
)
