"""Fixtures for the robot tests: the project rig, a manual clock, and small rigs built in code."""

from __future__ import annotations

import pytest

from robot.config import RigConfig, load_rig


class ManualClock:
    """A clock the test advances by hand; ``sleep`` advances it too (for easing loops)."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


@pytest.fixture(scope="session")
def rig() -> RigConfig:
    return load_rig()


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


class SimRig:
    """The real SDK on a simulated chain in this process, on the chain's virtual clock."""

    def __init__(self, rig: RigConfig, **chain_kw):
        from robot.simulated.chain import SimChain
        from robot.simulated.fakeport import FakePortHandler

        self.rig = rig
        self.chain = SimChain.from_rig(rig, **chain_kw)
        self.port = FakePortHandler(self.chain, latency_ms=1.0)
        self.overruns = 0
        self.bus_time: list[float] = []

    def clock(self) -> float:
        return self.chain.now

    def sleep(self, dt: float) -> None:
        self.chain.advance_to(self.chain.now + dt)

    def backend(self, **kw):
        from robot.dynamixel.backend import DynamixelBackend

        return DynamixelBackend(self.rig, port_handler=self.port, clock=self.clock, **kw)

    def gate(self, backend=None):
        from robot.safety import SafetyGate

        return SafetyGate(backend or self.backend(), self.rig, clock=self.clock, sleep=self.sleep)

    def frames(self, gate, n: int, targets=lambda k: {}) -> list[dict]:
        """Send n frames at the rig's frame rate; the bus time of each frame is recorded and a
        frame that outlasts its period counts as an overrun."""
        period = 1.0 / self.rig.frame_rate
        out = []
        for k in range(n):
            start = self.chain.now
            out.append(gate.send(targets(k)))
            used = self.chain.now - start
            self.bus_time.append(used)
            if used > period:
                self.overruns += 1
            else:
                self.chain.advance_to(start + period)
        return out


@pytest.fixture
def sim_rig(rig: RigConfig) -> SimRig:
    return SimRig(rig)


@pytest.fixture
def make_sim_rig(rig: RigConfig):
    return lambda **kw: SimRig(kw.pop("rig", rig), **kw)


@pytest.fixture(scope="session")
def replay_files(tmp_path_factory):
    """What ``nsa replay --backend dynamixel`` needs, small: a laugh-only bank of one performer,
    a retarget fitted on few rig poses (a file: the run never imports MuJoCo) and a 6 s clip."""
    import numpy as np

    from nsa.corpus import make_corpus
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank
    from nsa.io.audio import save_audio
    from nsa.live.pipeline import bank_neutral_face
    from sim.rig import FaceRig, fit_retarget

    root = tmp_path_factory.mktemp("replay")
    data = Dataset.load(make_corpus(root / "corpus", performers=1, takes=2, seed=1, actions=("laugh",)))
    bank = train_bank(data, mode="action", n_states=3, seed=0, params={"n_restarts": 1, "n_iter": 5})
    retarget = fit_retarget(FaceRig.from_xml_path(None, None), n_samples=200, seed=0,
                            source_neutral=bank_neutral_face(bank))
    take = data.load_take(data.takes[0])
    clip = save_audio(root / "long.wav", np.tile(take.audio, 4), 48000)
    return {"bank": bank.save(root / "bank"), "retarget": retarget.save(root / "retarget"), "clip": clip}
