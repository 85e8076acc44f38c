"""Shared probe trajectories: time alignment of the rollout, and Table 2 reading them."""

from pathlib import Path

import numpy as np
import torch

from phbench import probes
from phbench.nets.rssm import State
from phbench.report.tables import build_table
from tests.fixtures import runs as fixture

REPO = Path(__file__).resolve().parents[2]


class _Recorder(torch.nn.Module):
    """Stands in for an agent: deter_t = [action it was given at t, is_first_t, t, ...]."""

    def __init__(self, deter: int = 8) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(()))
        self.deter = deter
        self.encoder = lambda image: image.flatten(2).float().mean(-1, keepdim=True)
        self.dynamics = self

    def initial(self, batch: int, device=None) -> State:
        return State(torch.zeros(batch, self.deter), torch.zeros(batch, 1, 1))

    def observe(self, embed, action, is_first, state):
        B, T, _ = embed.shape
        steps = torch.arange(T, dtype=torch.float32).expand(B, T)[..., None]
        deter = torch.cat([action, is_first[..., None].float(), steps], -1)
        deter = torch.nn.functional.pad(deter, (0, self.deter - deter.shape[-1]))
        return State(deter, torch.zeros(B, T, 1, 1)), None

    def evaluation_probes(self, trace, deter):
        return {"ph_x": deter[:, :2] * 2.0, "energy_true": np.zeros(len(deter))}


def _trajectories(episodes: int = 2, steps: int = 6, act_dim: int = 2) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    action = rng.uniform(-1, 1, (episodes, steps, act_dim)).astype(np.float32)
    action[:, -1] = 0.0  # nothing is executed after the last observation
    is_first = np.zeros((episodes, steps), dtype=bool)
    is_first[:, 0] = True
    return {
        "image": rng.integers(0, 255, (episodes, steps, 3, 4, 4), dtype=np.uint8),
        "action": action,
        "is_first": is_first,
        "qpos": rng.normal(size=(episodes, steps, 3)),
        "energy": rng.normal(size=(episodes, steps, 2)),
    }


def test_rollout_gets_the_action_that_led_to_each_observation() -> None:
    data = _trajectories()
    out = probes.phase_probes(_Recorder(deter=8), data)
    deter_phys = out["deter_phys"]  # first D/4 = 2 units: the action given at each step
    assert deter_phys.shape == (2, 6, 2)
    np.testing.assert_array_equal(deter_phys[:, 0], 0.0)  # zero action with is_first at t = 0
    np.testing.assert_array_equal(deter_phys[:, 1:], data["action"][:, :-1])


def test_method_phase_space_kept_and_energy_arrays_dropped() -> None:
    out = probes.phase_probes(_Recorder(deter=8), _trajectories())
    assert set(out) == {"deter_phys", "ph_x"}
    assert out["ph_x"].shape == (2, 6, 2)


def test_rollout_restores_the_global_torch_rng() -> None:
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    probes.phase_probes(_Recorder(), _trajectories())
    torch.testing.assert_close(torch.rand(3), expected)


def test_table2_prefers_shared_trajectories(tmp_path: Path) -> None:
    root = fixture.make_runs(tmp_path / "runs")
    own = build_table(
        "table2_phase_volume", fixture.fixture_selection(root, tmp_path / "own"), (), fixture.TASKS
    )
    assert any("own first final-evaluation episode" in note for note in own.notes)
    # The shared states of every compared run: an isotropic Gaussian with a known log volume.
    rng = np.random.default_rng(1)
    for method in ("r2dreamer", "ph_dreamer"):
        for run in sorted((root / fixture.EXPERIMENT / method).glob("*/seed*")):
            states = rng.normal(scale=2.0, size=(4, 400, 32))
            np.savez(run / "phase_probes.npz", deter_phys=states)
    shared = build_table(
        "table2_phase_volume",
        fixture.fixture_selection(root, tmp_path / "shared"),
        (),
        fixture.TASKS,
    )
    assert not any("not built" in note for note in shared.notes)
    value = shared.cell("cheetah_run", "ours", "r2dreamer")["value"]
    assert abs(value - 32 * np.log(2.0)) < 0.3  # all 32 components kept: 32 log 2
    assert value != own.cell("cheetah_run", "ours", "r2dreamer")["value"]
