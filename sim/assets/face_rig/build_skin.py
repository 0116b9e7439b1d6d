"""Generate the face rig's skin and small meshes: ``face_skin.xml`` (included by face_rig.xml)
and ``face_skin.png`` (its texture), from nothing but numpy and the body positions of face_rig.xml.

    .venv/bin/python sim/assets/face_rig/build_skin.py

The head is modelled as a signed-distance field (cranium, midface, jaw, nose, brow ridge,
cheekbones, lips; eye sockets carved out) and sampled by casting rays from a point behind the
mouth along a latitude-longitude grid, so the skin is one connected sheet, dense on the face.
The grid row on the lips' meeting line is split between the mouth corners: the upper copies
ride on the upper lip, the lower ones on the lower lip and jaw, so the lips part over the teeth.
Each vertex is bound (MuJoCo ``<skin>`` bones, linear blend) to the bodies whose servos move
that part of a face: jaw, lips, mouth corners, cheeks, brows, and the fixed pedestal for the
base of the neck. Eyeballs, irises, lids, teeth, mouth cavity, ears and shoulders are geoms in
face_rig.xml; the lids, lashes and teeth are meshes generated here. Deterministic: running it
twice writes the same bytes.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RIG_XML = HERE / "face_rig.xml"
OUT_XML = HERE / "face_skin.xml"
OUT_PNG = HERE / "face_skin.png"

# Ray origin (skull frame, m): behind the lips at their height, so the lips' meeting line is
# (nearly) one grid row.
CENTER = np.array([0.0, 0.0, -0.055])
R_MAX = 0.32
MOUTH_Z = -0.065           # the lips meet here (between UL_C and LL_C, at the corners' height)
CORNER = np.array([0.088, 0.025, -0.065])   # left mouth corner on the skin (MC_L is 2 mm proud)
N_THETA, N_PHI = 150, 112
TEX = 1024


# --- signed distances (negative inside) -------------------------------------------------------
def ellipsoid(p: np.ndarray, c, r) -> np.ndarray:
    q = (p - np.asarray(c)) / np.asarray(r)
    k = np.linalg.norm(q, axis=-1)
    return (k - 1.0) * np.min(r)


def capsule(p: np.ndarray, a, b, r) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1) - r


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0, 1)
    return b * (1 - h) + a * h - k * h * (1 - h)


def smax(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    return -smin(-a, -b, k)


def mirrored(f, p: np.ndarray) -> np.ndarray:
    """f evaluated for the left feature on both sides (the face is symmetric in y)."""
    q = p.copy()
    q[..., 1] = np.abs(q[..., 1])
    return f(q)


def head_sdf(p: np.ndarray) -> np.ndarray:
    d = ellipsoid(p, (-0.008, 0, 0.024), (0.098, 0.079, 0.100))                 # cranium
    d = smin(d, ellipsoid(p, (0.032, 0, -0.032), (0.058, 0.060, 0.062)), 0.02)  # midface
    d = smin(d, ellipsoid(p, (0.036, 0, -0.078), (0.052, 0.052, 0.034)), 0.02)  # mandible
    d = smin(d, ellipsoid(p, (0.074, 0, -0.094), (0.017, 0.020, 0.015)), 0.012)  # chin
    d = smin(d, mirrored(lambda q: capsule(q, (0.000, 0.054, -0.035), (0.052, 0.038, -0.090), 0.009), p), 0.02)
    d = smin(d, capsule(p, (-0.012, 0, -0.06), (-0.012, 0, -0.24), 0.052), 0.03)  # neck
    # nose: bridge, tip, wings
    d = smin(d, capsule(p, (0.082, 0, 0.002), (0.104, 0, -0.027), 0.0068), 0.008)
    d = smin(d, ellipsoid(p, (0.1035, 0, -0.0315), (0.011, 0.0095, 0.0085)), 0.006)
    d = smin(d, mirrored(lambda q: ellipsoid(q, (0.093, 0.0135, -0.035), (0.008, 0.0065, 0.0065)), p), 0.005)
    # brow ridge and cheekbones
    d = smin(d, mirrored(lambda q: capsule(q, (0.083, 0.004, 0.017), (0.079, 0.030, 0.022), 0.0075), p), 0.012)
    d = smin(d, mirrored(lambda q: capsule(q, (0.079, 0.030, 0.022), (0.062, 0.056, 0.016), 0.0070), p), 0.012)
    d = smin(d, mirrored(lambda q: ellipsoid(q, (0.058, 0.046, -0.020), (0.022, 0.020, 0.014)), p), 0.02)
    # lips, and the crease where they meet
    d = smin(d, ellipsoid(p, (0.0875, 0, -0.0595), (0.0125, 0.026, 0.0072)), 0.006)
    d = smin(d, ellipsoid(p, (0.0860, 0, -0.0715), (0.0120, 0.0245, 0.0080)), 0.006)
    slab = np.maximum(np.abs(p[..., 2] - MOUTH_Z) - 0.0006, np.abs(p[..., 1]) - 0.026)
    d = smax(d, -np.maximum(slab, 0.086 - p[..., 0]), 0.0025)
    # eye sockets, deep enough that the eyeball (r 12 mm at x 70 mm) shows through an almond
    d = smax(d, -mirrored(lambda q: ellipsoid(q, (0.0835, 0.032, 0.0025), (0.0155, 0.0132, 0.0068)), p), 0.0025)
    return d


def raycast(dirs: np.ndarray) -> np.ndarray:
    """Distance from CENTER to the outermost surface crossing along each unit direction."""
    steps = np.linspace(R_MAX, 0.0, 641)
    n = len(dirs)
    r_out = np.full(n, np.nan)
    lo = np.zeros(n)
    hi = np.zeros(n)
    for a, b in zip(steps[:-1], steps[1:]):
        todo = np.isnan(r_out)
        if not todo.any():
            break
        inside = head_sdf(CENTER + b * dirs[todo]) < 0
        idx = np.flatnonzero(todo)[inside]
        r_out[idx], lo[idx], hi[idx] = b, b, a
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        inside = head_sdf(CENTER + mid[:, None] * dirs) < 0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    return 0.5 * (lo + hi)


def direction(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], axis=-1)


def dense_front(u: np.ndarray, a: float, span: float) -> np.ndarray:
    """Map u in [-1, 1] to an angle in [-span, span], ``a`` times as dense at 0 as uniform."""
    return span * (u / a + (1 - 1 / a) * u ** 3)


def mouth_phi() -> float:
    """Elevation of the ray from CENTER that meets the skin at MOUTH_Z straight ahead."""
    lo, hi = -0.5, 0.3
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        z = CENTER[2] + raycast(direction(np.zeros(1), np.array([mid])))[0] * np.sin(mid)
        lo, hi = (mid, hi) if z < MOUTH_Z else (lo, mid)
    return 0.5 * (lo + hi)


# --- the grid ---------------------------------------------------------------------------------
def build_grid() -> dict[str, np.ndarray]:
    theta = dense_front(np.linspace(-1, 1, N_THETA + 1), 3.2, np.pi)
    # Rows: dense on the face (elevation ~ -0.5 .. 0.9 rad from CENTER), one row exactly on
    # the mouth line, a pole cap on top.
    phi = 0.2 + dense_front(np.linspace(-1, 1, N_PHI), 2.6, np.pi / 2 - 0.2 - 0.06)
    phi = phi[phi > -np.pi / 2 + 0.3]
    phi_m = mouth_phi()
    k = int(np.argmin(np.abs(phi - phi_m)))
    phi[k] = phi_m
    T, P = np.meshgrid(theta, phi)                     # (rows, cols)
    dirs = direction(T, P).reshape(-1, 3)
    r = raycast(dirs).reshape(T.shape)
    pts = CENTER + r[..., None] * direction(T, P)
    return {"theta": theta, "phi": phi, "row_mouth": np.array(k), "pts": pts}


def mesh_from_grid(g: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (V, 3), texcoords (V, 2), faces (F, 3) and a flag (V,) for the lower lip copies."""
    pts = g["pts"]
    rows, cols = pts.shape[:2]
    idx = np.arange(rows * cols).reshape(rows, cols)
    verts = pts.reshape(-1, 3)
    u = np.linspace(0, 1, cols)
    v = np.linspace(0, 1, rows)
    uv = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)
    lip_row = np.zeros(len(verts), dtype=int)   # +1 upper copy on the mouth line, -1 lower copy
    # split the mouth row strictly between the corners
    k = int(g["row_mouth"])
    theta_c = np.arctan2(CORNER[1] - CENTER[1], CORNER[0] - CENTER[0])
    inner = np.flatnonzero(np.abs(g["theta"]) < theta_c)[1:-1]
    dup: dict[int, int] = {}
    extra_v: list[np.ndarray] = []
    extra_uv: list[np.ndarray] = []
    for c in inner:
        dup[c] = len(verts) + len(extra_v)
        extra_v.append(verts[idx[k, c]])
        extra_uv.append(uv[idx[k, c]])
    verts = np.vstack([verts, np.array(extra_v)])
    uv = np.vstack([uv, np.array(extra_uv)])
    lip_row[[idx[k, c] for c in inner]] = 1
    lip_row = np.concatenate([lip_row, -np.ones(len(extra_v), dtype=int)])
    faces = []
    for i in range(rows - 1):
        for j in range(cols - 1):
            a, b, c, d = idx[i, j], idx[i, j + 1], idx[i + 1, j + 1], idx[i + 1, j]
            if i == k - 1:  # the quad below the mouth row uses the lower copies on its top edge
                c = dup.get(j + 1, c)
                d = dup.get(j, d)
            faces += [(a, c, b), (a, d, c)]
    # pole cap on top
    top = len(verts)
    verts = np.vstack([verts, pts[-1].mean(axis=0)[None]])
    uv = np.vstack([uv, [[0.5, 1.0]]])
    lip_row = np.concatenate([lip_row, [0]])
    for j in range(cols - 1):
        faces.append((idx[-1, j], idx[-1, j + 1], top))
    tri = np.array(faces, dtype=np.int64)
    normal = np.cross(verts[tri[:, 1]] - verts[tri[:, 0]], verts[tri[:, 2]] - verts[tri[:, 0]])
    keep = np.linalg.norm(normal, axis=1) > 1e-12
    # counter-clockwise seen from outside: the surface is star-shaped about CENTER
    out = np.einsum("ij,ij->i", normal, verts[tri].mean(axis=1) - CENTER) < 0
    tri[out] = tri[out][:, ::-1]
    return verts, uv, tri[keep], lip_row


# --- binding to the rig's bodies --------------------------------------------------------------
def ramp(v: np.ndarray, a: float, b: float) -> np.ndarray:
    t = np.clip((v - a) / (b - a), 0, 1)
    return t * t * (3 - 2 * t)


def gauss(p: np.ndarray, c, s) -> np.ndarray:
    return np.exp(-0.5 * (((p - np.asarray(c)) / np.asarray(s)) ** 2).sum(axis=-1))


def bone_weights(p: np.ndarray, lip_row: np.ndarray) -> dict[str, np.ndarray]:
    """Per-body weights (V,) summing to 1, from the rest position (skull frame) of each vertex."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    ay = np.abs(y)
    w = {"skull": np.ones(len(p))}

    def take(name: str, frac: np.ndarray, sources: tuple[str, ...] | None = None) -> None:
        src = sources or tuple(w)
        got = np.zeros(len(p))
        for s in src:
            part = w[s] * frac
            w[s] = w[s] - part
            got += part
        w[name] = w.get(name, 0) + got

    # Jaw: below the lips' line between the corners, below a line running down and back from
    # the corners towards the jaw angle; fades out towards the ear and down the neck.
    boundary = MOUTH_Z - np.clip(ay - CORNER[1], 0, None) * 0.9
    jaw = ramp(boundary - z, -0.003, 0.008) * ramp(x, -0.015, 0.035) * ramp(z, -0.155, -0.105)
    lower, mouth = lip_row < 0, lip_row > 0
    jaw = np.where(lower, 1.0, np.where(mouth, 0.0, jaw))
    take("jaw", jaw)
    ll = ramp(-(z - MOUTH_Z), -0.001, 0.0) * ramp(-(z - (MOUTH_Z - 0.020)), 0.0, 0.008) \
        * ramp(CORNER[1] + 0.004 - ay, 0.0, 0.008) * ramp(x, 0.068, 0.08)
    ll = np.where(lower, 1.0, ll) * ramp(CORNER[1] + 0.002 - ay, 0.0, 0.006)
    take("lower_lip", ll, ("jaw",))
    ul = ramp(z - MOUTH_Z, -0.001, 0.0) * ramp((MOUTH_Z + 0.022) - z, 0.0, 0.008) \
        * ramp(CORNER[1] + 0.004 - ay, 0.0, 0.008) * ramp(x, 0.07, 0.082)
    ul = np.where(lower, 0.0, np.where(mouth, 1.0, ul) * ramp(CORNER[1] + 0.002 - ay, 0.0, 0.006))
    take("upper_lip", ul, ("skull",))
    for side, s in (("l", 1), ("r", -1)):
        c = CORNER * [1, s, 1]
        take(f"corner_{side}", 0.95 * gauss(p, c, (0.012, 0.008, 0.007)) * (s * y > 0))
        take(f"cheek_{side}", 0.9 * gauss(p, (0.070, s * 0.046, -0.036), (0.02, 0.013, 0.013)) * (s * y > 0))
        take(f"brow_inner_{side}", 0.95 * gauss(p, (0.088, s * 0.016, 0.022), (0.02, 0.009, 0.009)) * (s * y > 0))
        take(f"brow_outer_{side}", 0.95 * gauss(p, (0.077, s * 0.045, 0.023), (0.02, 0.012, 0.010)) * (s * y > 0))
    take("pedestal", ramp(-z, 0.105, 0.175))
    return w


# --- texture ----------------------------------------------------------------------------------
SKIN = np.array([0.86, 0.67, 0.56])
LIP = np.array([0.70, 0.33, 0.33])
HAIR = np.array([0.22, 0.14, 0.09])
BROW = np.array([0.20, 0.13, 0.08])


def paint(p: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] for rest-pose surface points (N, 3) in the skull frame."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    ay = np.abs(y)
    col = np.tile(SKIN, (len(p), 1))
    # cheek warmth and a little shade around the eyes
    blush = 0.10 * gauss(p * [1, 1, 1], (0.07, 0.0, -0.03), (0.03, 0.2, 0.02)) * ramp(ay, 0.02, 0.04)
    col = col * (1 - blush[:, None]) + np.array([0.85, 0.45, 0.42]) * blush[:, None]
    shade = 0.18 * np.exp(-0.5 * (((ay - 0.032) / 0.012) ** 2 + ((z - 0.004) / 0.010) ** 2)) * (x > 0.05)
    col = col * (1 - shade[:, None])
    # lips: vermilion above and below the meeting line, narrowing to the corners
    across = np.clip(1 - (ay / 0.0255) ** 2, 0, None)
    bow = 1 - 0.25 * np.exp(-0.5 * (y / 0.004) ** 2)
    up_h = 0.0072 * np.sqrt(across) * bow
    lo_h = 0.0085 * np.sqrt(across)
    lip = ((z >= MOUTH_Z - lo_h) & (z <= MOUTH_Z + up_h) & (x > 0.074)).astype(float)
    edge = np.minimum(np.clip((z - (MOUTH_Z - lo_h)) / 0.0012, 0, 1), np.clip((MOUTH_Z + up_h - z) / 0.0012, 0, 1))
    lip = lip * edge
    col = col * (1 - lip[:, None]) + LIP * lip[:, None]
    # nostrils
    nos = np.exp(-0.5 * (((ay - 0.0085) / 0.0030) ** 2 + ((z + 0.0385) / 0.0022) ** 2 + ((x - 0.101) / 0.006) ** 2))
    col = col * (1 - 0.8 * nos[:, None])
    # brows: an arch from the inner end to the tail, thinning outwards
    t = np.clip((ay - 0.010) / 0.044, 0, 1)
    arch_z = 0.0175 + 0.010 * np.sin(np.pi * np.clip(t * 0.85, 0, 1))
    thick = 0.0030 * (1.15 - 0.6 * t)
    brow = np.clip(1.2 - np.abs(z - arch_z) / thick, 0, 1) * (ay > 0.008) * (ay < 0.058) * (x > 0.05)
    col = col * (1 - brow[:, None]) + BROW * brow[:, None]
    # hair: above a hairline across the forehead, over the crown and down the back to the nape
    around = np.arctan2(ay, x)  # 0 straight ahead, pi/2 at the ear, pi at the back
    hairline = np.interp(around, [0, 0.55, 1.05, 1.35, 1.75, 2.1, np.pi],
                         [0.073, 0.070, 0.040, 0.022, 0.022, -0.03, -0.075])
    sideburn = (around > 1.1) & (around < 1.45) & (z > -0.012)
    hair = np.clip((z - hairline) / 0.004, 0, 1)
    hair = np.maximum(hair, sideburn * np.clip((z + 0.02) / 0.004, 0, 1))
    hair = hair * ramp(z, -0.11, -0.09)
    col = col * (1 - hair[:, None]) + HAIR * hair[:, None]
    return np.clip(col, 0, 1)


def texture(g: dict[str, np.ndarray]) -> np.ndarray:
    """(TEX, TEX, 3) uint8; MuJoCo puts image row 0 at v = 0."""
    from scipy.interpolate import RegularGridInterpolator

    pts = g["pts"]
    rows, cols = pts.shape[:2]
    interp = RegularGridInterpolator((np.linspace(0, 1, rows), np.linspace(0, 1, cols)), pts)
    v, u = np.meshgrid(np.linspace(0, 1, TEX), np.linspace(0, 1, TEX), indexing="ij")
    p = interp(np.stack([v.ravel(), u.ravel()], axis=1))
    # the split row lies on the lips' line; points there are lip either way
    img = paint(p).reshape(TEX, TEX, 3)
    return (np.clip(img, 0, 1) * 255).round().astype(np.uint8)


# --- small meshes -----------------------------------------------------------------------------
def shell_patch(radius: float, thick: float, el: tuple[float, float], az: float, n: int = 16,
                fold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed curved plate: part of a spherical shell around the origin, facing +x, spanning
    elevation ``el`` (rad, about the y axis) and +-``az`` across; ``fold`` thickens the lower
    edge (the lid rim)."""
    e = np.linspace(el[0], el[1], n)
    a = np.linspace(-az, az, 2 * n)
    E, A = np.meshgrid(e, a, indexing="ij")
    # the lateral arc swept about the y axis (the lid's hinge): equally wide at every elevation,
    # so a lid turned by any angle still spans the eye from corner to corner
    d = np.stack([np.cos(A) * np.cos(E), np.sin(A), np.cos(A) * np.sin(E)], axis=-1)
    rim = fold * np.exp(-((E - el[0]) / 0.12) ** 2)
    outer = d * (radius + thick + rim)[..., None]
    inner = d * radius
    verts = np.concatenate([outer.reshape(-1, 3), inner.reshape(-1, 3)])
    m = E.size
    idx = np.arange(m).reshape(E.shape)
    faces = []
    R, C = E.shape
    for i in range(R - 1):
        for j in range(C - 1):
            a0, b0, c0, d0 = idx[i, j], idx[i, j + 1], idx[i + 1, j + 1], idx[i + 1, j]
            faces += [(a0, b0, c0), (a0, c0, d0), (a0 + m, c0 + m, b0 + m), (a0 + m, d0 + m, c0 + m)]
    ring = [idx[0, j] for j in range(C)] + [idx[i, C - 1] for i in range(1, R)] + \
        [idx[R - 1, j] for j in range(C - 2, -1, -1)] + [idx[i, 0] for i in range(R - 2, 0, -1)]
    for s, t in zip(ring, ring[1:] + ring[:1]):
        faces += [(s, s + m, t), (t, s + m, t + m)]
    return verts, np.array(faces)


def arch_ribbon(radius: float, depth: float, height: float, span: float, n: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed U-shaped band (a row of teeth): an arc of ``radius`` around the origin facing +x,
    ``depth`` thick radially, ``height`` tall (z from 0 to -height), across +-``span`` rad."""
    a = np.linspace(-span, span, n)
    ring = []
    for rr, zz in ((radius, 0.0), (radius, -height), (radius - depth, -height), (radius - depth, 0.0)):
        ring.append(np.stack([rr * np.cos(a), rr * np.sin(a), np.full(n, zz)], axis=1))
    verts = np.concatenate(ring)
    faces = []
    for k in range(4):
        s, t = k * n, ((k + 1) % 4) * n
        for j in range(n - 1):
            faces += [(s + j, t + j, t + j + 1), (s + j, t + j + 1, s + j + 1)]
    for j0 in (0, n - 1):  # end caps
        q = [k * n + j0 for k in range(4)]
        cap = [(q[0], q[2], q[1]), (q[0], q[3], q[2])] if j0 == 0 else [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
        faces += cap
    return verts, np.array(faces)


# --- output -----------------------------------------------------------------------------------
def body_world_positions(xml: Path) -> dict[str, np.ndarray]:
    """World positions of every body at qpos0 (the rig has no body rotations in its rest pose)."""
    out: dict[str, np.ndarray] = {}

    def walk(el: ET.Element, base: np.ndarray) -> None:
        for b in el.findall("body"):
            if b.get("quat") or b.get("euler") or b.get("axisangle"):
                raise SystemExit(f"body {b.get('name')}: rotated bodies are not supported here")
            pos = base + np.array([float(v) for v in b.get("pos", "0 0 0").split()])
            out[str(b.get("name"))] = pos
            walk(b, pos)

    world = ET.parse(xml).getroot().find("worldbody")
    if world is None:
        raise SystemExit(f"{xml}: no <worldbody>")
    walk(world, np.zeros(3))
    return out


def fmt(a: np.ndarray, digits: int = 5) -> str:
    return " ".join(f"{v:.{digits}f}".rstrip("0").rstrip(".") if "." in f"{v:.{digits}f}" else f"{v}"
                    for v in np.asarray(a).ravel())


def ints(a: np.ndarray) -> str:
    return " ".join(str(int(v)) for v in np.asarray(a).ravel())


def main() -> None:
    import imageio.v2 as imageio

    bodies = body_world_positions(RIG_XML)
    skull = bodies["skull"]
    g = build_grid()
    verts, uv, faces, lip_row = mesh_from_grid(g)
    weights = bone_weights(verts, lip_row)
    world = verts + skull
    lines = ["<!-- Generated by build_skin.py: do not edit by hand. -->", "<mujocoinclude>", "  <asset>",
             '    <texture name="face_skin" type="2d" file="face_skin.png"/>',
             '    <material name="face_skin" texture="face_skin" specular="0.25" shininess="0.25" reflectance="0"/>']
    lid_v, lid_f = shell_patch(0.0123, 0.0011, (0.70, 2.1), 1.15, fold=0.0006)
    lash_v, lash_f = shell_patch(0.0135, 0.0004, (0.72, 0.80), 0.95, n=6)
    upper_v, upper_f = arch_ribbon(0.024, 0.004, 0.0085, 0.95)
    lower_v, lower_f = arch_ribbon(0.0225, 0.004, 0.0075, 0.9)
    for name, (v, f) in {"lid_shell": (lid_v, lid_f), "lash": (lash_v, lash_f),
                         "teeth_upper": (upper_v, upper_f), "teeth_lower": (lower_v, lower_f)}.items():
        lines.append(f'    <mesh name="{name}" vertex="{fmt(v, 6)}" face="{ints(f)}"/>')
    lines += ["  </asset>", "  <deformable>",
              f'    <skin name="face_skin" material="face_skin" group="2" vertex="{fmt(world, 5)}"',
              f'          texcoord="{fmt(uv, 5)}" face="{ints(faces)}">']
    for name, w in weights.items():
        ids = np.flatnonzero(w > 1e-3)
        if not len(ids):
            continue
        lines.append(f'      <bone body="{name}" bindpos="{fmt(bodies[name] if name != "pedestal" else np.zeros(3))}" '
                     f'bindquat="1 0 0 0" vertid="{ints(ids)}" vertweight="{fmt(w[ids], 4)}"/>')
    lines += ["    </skin>", "  </deformable>", "</mujocoinclude>", ""]
    OUT_XML.write_text("\n".join(lines))
    imageio.imwrite(OUT_PNG, texture(g))
    print(f"{OUT_XML.name}: {len(verts)} vertices, {len(faces)} faces, {len(weights)} bones; {OUT_PNG.name}")


if __name__ == "__main__":
    main()
