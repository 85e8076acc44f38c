"""What the replay feeds the updates, checked against what the env did, in one real short run.

`tests.online.recorded_run` trains r2dreamer (model=tiny) on walker_walk pixels through the
real OnlineLoop, ReplayStream and Trainer, with two training envs (two replay streams), two
evaluation envs, episodes of 20 agent steps and 24 steps per stream, so that windows cross
episode boundaries and the FIFO wraps around. Every env step, replay call and update is
recorded in order; the tests compare each batch with the env's own record.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from phbench.data.datamodule import to_batch
from phbench.data.replay import Replay
from tests.online import recorded_run

ENVS = 2
CAPACITY = 48 // ENVS  # per stream: train.replay_capacity of tests.online.SMALL_RUN / env_num
WINDOW = 9  # batch_length 8 + the context step
B, T, RATIO = 2, 8, 8  # tests.online.SMALL_RUN


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> dict:
    run_dir = tmp_path_factory.mktemp("online")
    overrides = (f"train.env_num={ENVS}", f"train.eval_env_num={ENVS}", "budget.eval_episodes=3")
    return recorded_run(run_dir, *overrides) | {"run_dir": run_dir}


def streams(env_index, start) -> list[tuple[int, int]]:
    """(stream, start position) of each window of a sample or batch."""
    return list(zip(np.asarray(env_index).tolist(), np.asarray(start).tolist(), strict=True))


def compressed(events: list[str]) -> list[str]:
    """Events without env calls, runs of adds as one 'collect'."""
    out: list[str] = []
    for event in events:
        if event in ("reset", "env_step"):
            continue
        name = "collect" if event == "add" else event
        if not (name == "collect" and out and out[-1] == "collect"):
            out.append(name)
    return out


def adds_before(events: list[str], name: str) -> list[int]:
    """For each `name` event, how many replay adds came before it."""
    counts, adds = [], 0
    for event in events:
        adds += event == "add"
        if event == name:
            counts.append(adds)
    return counts


def test_update_order_is_sample_ahead_then_collect_update_write(run) -> None:
    """The order the loop module docstring states: Lightning draws batch n+1 before the
    collection for update n; then update n trains on batch n and writes its latents back."""
    recorder = run["recorder"]
    n = len(recorder.updates)
    assert n == run["loop"].updates > 10
    steady = ["collect", "update", "write", "sample"] * (n - 1)
    assert compressed(recorder.events) == ["collect", "sample", "sample", *steady] + [
        "collect",
        "update",
        "write",
    ]
    # Each update trains on the batch drawn for it (the n-th sample).
    for update, sample in zip(recorder.updates, recorder.samples, strict=False):
        np.testing.assert_array_equal(update["batch"].start.numpy(), sample["window"]["start"])
    # So batch n (n >= 2) is drawn right after update n-2's write-back: it holds the steps
    # stored up to update n-2 and misses the collections for updates n-1 and n (2 x B*T /
    # train_ratio = 4 agent steps here, 2 lock-step adds of both envs) and update n-1's
    # write-back.
    sampled = adds_before(recorder.events, "sample")
    started = adds_before(recorder.events, "update")
    adds_per_update = B * T // RATIO // ENVS
    for k in range(2, n):
        assert sampled[k] == started[k - 2]
        if k < n - 1:  # the last update collects only what is left of the budget
            assert started[k] - sampled[k] == 2 * adds_per_update


def test_windows_hold_the_steps_stored_at_their_positions_across_the_wrap(run) -> None:
    recorder = run["recorder"]
    wrapped = crossing = 0
    for sample in recorder.samples:
        window = sample["window"]
        for b, (i, start) in enumerate(streams(window["env_index"], window["start"])):
            total = int(sample["total"][i])
            assert max(0, total - CAPACITY) <= start and start + WINDOW <= total  # live steps
            wrapped += total > CAPACITY
            crossing += start % CAPACITY + WINDOW > CAPACITY  # physically split window
            for w in range(WINDOW):
                stored = recorder.added[start + w]
                for key in ("image", "action", "reward", "is_first", "is_last", "qpos"):
                    np.testing.assert_array_equal(window[key][b, w], stored[key][i], err_msg=key)
    assert wrapped and crossing  # sampling happened after the wrap, also across it


def test_batch_pairs_each_image_with_the_action_that_led_to_it(run) -> None:
    """Against the env's record: obs k of env i came from env.step(action k-1), or from a reset
    after an `is_last` (then the stored action is zero); reward and flags are those of image[t].
    Stream i's position p holds env i's p-th observation (one lock-step add per agent step)."""
    recorder = run["recorder"]
    obs, actions = recorder.train_obs, recorder.train_actions
    boundaries = 0
    for update in recorder.updates:
        batch = update["batch"]
        for b, (i, start) in enumerate(streams(batch.env_index, batch.start)):
            for t in range(batch.shape[1]):
                now, before = obs[start + t + 1], obs[start + t]
                led_to = actions[start + t][i] * (not before["is_last"][i])
                np.testing.assert_array_equal(batch.image[b, t].numpy(), now["image"][i])
                np.testing.assert_array_equal(batch.action[b, t].numpy(), led_to)
                assert float(batch.reward[b, t]) == np.float32(now["reward"][i])
                for key in ("is_first", "is_last", "is_terminal"):
                    assert bool(getattr(batch, key)[b, t]) == bool(now[key][i]), key
                boundaries += t > 0 and bool(now["is_first"][i])
            for w in range(batch.shape[1] + 1):  # physics arrays cover the context step too
                qpos = obs[start + w]["qpos"][i].astype(np.float32)  # stored as float32
                np.testing.assert_array_equal(batch.qpos[b, w].numpy(), qpos)
    assert boundaries > 0  # some windows cross into a new episode


def test_initial_latent_is_the_latest_written_for_the_step_before_the_window(run) -> None:
    """Replays the run's events on a model of the latent store: collection stores the acting
    posterior at a step's position, update n's output for batch step t goes to position
    start + 1 + t. Every sampled window (init included) must read that model's values."""
    recorder = run["recorder"]
    latest: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    adds = samples = updates = 0
    rewritten = 0
    for event in recorder.events:
        if event == "add":
            step = recorder.added[adds]
            for i in range(ENVS):
                latest[i, adds] = (step["deter"][i], step["stoch"][i])
            adds += 1
        elif event == "sample":
            window = recorder.samples[samples]["window"]
            for b, (i, start) in enumerate(streams(window["env_index"], window["start"])):
                for w in range(WINDOW):
                    deter, stoch = latest[i, start + w]
                    np.testing.assert_array_equal(window["deter"][b, w], deter)
                    np.testing.assert_array_equal(window["stoch"][b, w], stoch)
            batch = to_batch(window, run["cfg"].model.rssm.classes)
            np.testing.assert_array_equal(
                batch.init.deter.numpy(), window["deter"][:, 0].astype(np.float32)
            )
            np.testing.assert_array_equal(
                batch.init.stoch.argmax(-1).numpy(), window["stoch"][:, 0]
            )
            samples += 1
        elif event == "write":
            update = recorder.updates[updates]
            latent = update["latent"]
            batch = update["batch"]
            for b, (i, start) in enumerate(streams(batch.env_index, batch.start)):
                for t in range(latent.deter.shape[1]):
                    latest[i, start + 1 + t] = (
                        latent.deter[b, t].to(torch.float16).numpy(),
                        latent.stoch[b, t].argmax(-1).to(torch.uint8).numpy(),
                    )
                    rewritten += 1
            updates += 1
    assert samples == len(recorder.samples) and updates == len(recorder.updates) and rewritten


def test_rssm_state_resets_at_an_episode_start_inside_a_real_batch(run) -> None:
    """At an `is_first` step the posterior's deter does not depend on the context before it."""
    agent = run["agent"]
    for update in run["recorder"].updates:
        batch = update["batch"]
        hits = torch.nonzero(batch.is_first[:, 1:])
        if len(hits):
            b, t = int(hits[0, 0]), int(hits[0, 1]) + 1
            break
    else:
        pytest.fail("no episode start inside a batch")
    with torch.no_grad():
        embed = agent.encoder(batch.image[b : b + 1])
        args = (embed, batch.action[b : b + 1], batch.is_first[b : b + 1])
        init = type(batch.init)(batch.init.deter[b : b + 1], batch.init.stoch[b : b + 1])
        other = type(batch.init)(init.deter + 3.0, init.stoch.roll(1, -1))
        torch.manual_seed(0)
        post, _ = agent.dynamics.observe(*args, init)
        torch.manual_seed(1)
        post_other, _ = agent.dynamics.observe(*args, other)
    torch.testing.assert_close(post.deter[0, t], post_other.deter[0, t])
    assert not torch.allclose(post.deter[0, t - 1], post_other.deter[0, t - 1])


def test_evaluation_executes_the_policy_mean(run) -> None:
    recorder = run["recorder"]
    # Frame 0 and final, each 3 episodes on 2 envs: 2 rounds of 20 steps.
    assert len(recorder.eval_actions) == len(recorder.eval_acts) == 2 * 2 * 20
    for executed, act in zip(recorder.eval_actions, recorder.eval_acts, strict=True):
        np.testing.assert_allclose(executed, act["mean"], rtol=0, atol=1e-6)


def test_replay_grows_by_doubling_then_wraps_and_samples_live_steps() -> None:
    """A stream longer than the capacity: arrays grow 1024 -> 2048 -> 2500, the oldest steps
    are then overwritten, and every window holds consecutive live steps (checked by value)."""
    replay = Replay(num_envs=2, capacity=5000, seed=0)  # 2500 per stream
    sizes = set()

    def add(k: int) -> None:
        replay.add(
            {
                "position": np.array([k, 10_000 + k], dtype=np.int64),
                "deter": np.zeros((2, 1), np.float16),
            }
        )
        sizes.add(len(replay.arrays[0]["position"]))

    for k in range(2000):
        add(k)
    before = replay.sample(64, 30)
    for k in range(2000, 3100):
        add(k)
    after = replay.sample(256, 30)
    assert sizes == {1024, 2048, 2500} and len(replay) == 5000
    for window, total in ((before, 2000), (after, 3100)):
        offset = 10_000 * window["env_index"][:, None]
        expected = window["start"][:, None] + np.arange(30)[None] + offset
        np.testing.assert_array_equal(window["position"], expected)
        assert (window["start"] >= max(0, total - 2500)).all()
        assert (window["start"] + 30 <= total).all()
    assert (after["start"] % 2500 + 30 > 2500).any()  # windows across the physical wrap


def test_train_ratio_counts_the_agent_steps_of_every_env(run) -> None:
    """updates x B x T = train_ratio x agent steps since updates began, within one update."""
    loop = run["loop"]
    collected = loop.agent_steps - loop.train_start_steps
    assert loop.agent_steps == ENVS * int(run["replay"].total[0])  # lock-step: both streams
    assert abs(loop.updates - collected * RATIO / (B * T)) <= 1


def test_batches_come_from_every_stream(run) -> None:
    streams = {int(i) for u in run["recorder"].updates for i in u["batch"].env_index}
    assert streams == set(range(ENVS))


def test_each_evaluation_episode_is_counted_once(run) -> None:
    """3 episodes on 2 envs: two rounds, the second round's extra episode is not recorded."""
    evals = pd.read_csv(run["run_dir"] / "eval.csv")
    assert evals["env_frames"].tolist() == [0] * 3 + [120] * 3
    assert evals["episode"].tolist() == [0, 1, 2] * 2
    assert (evals["length"] == 20).all()  # 40 frames at action repeat 2
    # Episodes 0 and 1 ran side by side on the two eval envs (different seeds), episode 2 on env
    # 0 again after a reset: their returns differ.
    for _, rows in evals.groupby("env_frames"):
        assert rows["return"].nunique() == 3


def test_batch_map_reaches_every_tensor_including_the_initial_latent() -> None:
    """What `Batch.pin_memory` (a CUDA run's DataLoader) applies to a batch: every field."""
    from dataclasses import fields

    replay = Replay(num_envs=1, capacity=64, seed=0)
    for t in range(20):
        replay.add(
            {
                "image": np.full((1, 3, 4, 4), t, np.uint8),
                "action": np.full((1, 2), t, np.float32),
                "reward": np.full(1, t, np.float32),
                "is_first": np.array([t == 0]),
                "is_last": np.array([False]),
                "is_terminal": np.array([False]),
                "qpos": np.zeros((1, 3), np.float32),
                "energy": np.zeros((1, 2), np.float32),
                "deter": np.zeros((1, 8), np.float16),
                "stoch": np.zeros((1, 2), np.uint8),
            }
        )
    batch = to_batch(replay.sample(2, 5), classes=3)
    seen: list[torch.Tensor] = []
    mapped = batch.map(lambda tensor: seen.append(tensor) or tensor + 1)
    tensors = [getattr(batch, f.name) for f in fields(batch) if f.name != "init"]
    assert len(seen) == len(tensors) + 2  # and the latent's deter and stoch
    for field in fields(batch):
        if field.name != "init":
            assert torch.equal(getattr(mapped, field.name), getattr(batch, field.name) + 1)
    assert torch.equal(mapped.init.deter, batch.init.deter + 1)
    assert torch.equal(mapped.init.stoch, batch.init.stoch + 1)
