"""Smoke tests of the Wolpertinger-TD3 agent: every arm trains a few hundred steps of
Pendulum-v1 (no MuJoCo needed) in the embedded mode and leaves its logs, figure and
checkpoint; an interrupted run resumed by rerunning its command continues from the
saved step and ends exactly where an uninterrupted run does.

Needs jax, optax, gymnasium, matplotlib and the embedded mode (adaspace-embedded):
`pip install -r clients/python/agents/requirements.txt ./clients/python ./clients/python-embedded`.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, Iterator, List

import numpy as np
import pytest

pytest.importorskip("jax")
pytest.importorskip("optax")
pytest.importorskip("gymnasium")
pytest.importorskip("adaspace_embedded")

AGENT = Path(__file__).resolve().parents[1] / "wolpertinger_td3.py"
# Small and fast: 32-unit layers, batch 32, learning from step 100, Pendulum-v1's
# 200-step episodes, a checkpoint at every episode end, an adaptation every 100 steps;
# no figure unless a test asks for one.
SMALL = [
    "--env-id", "Pendulum-v1", "--size", "15", "--hidden", "32", "--batch-size", "32",
    "--learning-starts", "100", "--eval-every", "250", "--eval-episodes", "2",
    "--checkpoint-every", "200", "--adapt-every", "100", "--progress-every", "100", "--seed", "3", "--no-plot",
]


@pytest.fixture(scope="session", autouse=True)
def shared_compilation_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """JAX's persistent compilation cache in one directory for the whole session, so the
    dozen short runs below compile each jitted function once instead of once per run
    (most of a short run's CPU). A cached executable is the compiled program itself: a
    run's numbers do not depend on whether it came from the cache."""
    settings = {
        "JAX_COMPILATION_CACHE_DIR": str(tmp_path_factory.mktemp("jax-cache")),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
        "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0",
    }
    before = {k: os.environ.get(k) for k in settings}
    os.environ.update(settings)  # the agents' subprocesses inherit it
    yield
    for k, v in before.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def run(run_dir: Path, arm: str, steps: int, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(AGENT), *SMALL, "--arm", arm, "--total-steps", str(steps), "--run-dir", str(run_dir), *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def rows(path: Path) -> List[Dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("arm", ["continuous", "uniform", "adaptive", "snap"])
def test_each_arm_trains_and_logs(tmp_path: Path, arm: str) -> None:
    d = tmp_path / arm
    proc = run(d, arm, 500, "--plot")
    assert "step 500/500" in proc.stderr and "finished" in proc.stderr
    episodes = rows(d / "episodes.csv")
    assert [int(r["global_step"]) for r in episodes] == [200, 400]
    assert all(int(r["length"]) == 200 for r in episodes)
    evals = rows(d / "evals.csv")
    assert [(int(r["global_step"]), int(r["eval_episode"])) for r in evals] == [(250, 0), (250, 1), (500, 0), (500, 1)]
    assert all(np.isfinite(float(r["return"])) for r in evals + episodes)
    meta = json.loads((d / "meta.json").read_text())
    assert meta["status"] == "finished" and meta["steps"] == 500
    ckpt = d / "checkpoint"
    assert {p.name for p in ckpt.iterdir()} >= {"state.npz", "replay.npz", "progress.json", "pending.npy"}
    assert json.loads((ckpt / "progress.json").read_text())["step"] == 400  # the last episode end
    assert (d / "learning_curve.png").stat().st_size > 0
    adapt = rows(d / "adapt.csv")
    if arm in ("adaptive", "snap"):
        # Adaptations at 200, 300, 400, 500 on the 100 proto-actions collected since the last.
        assert [int(r["global_step"]) for r in adapt] == [200, 300, 400, 500]
        assert all(int(r["samples"]) == 100 for r in adapt)
        assert (ckpt / "session.bin").exists()
        assert int(adapt[-1]["version"]) >= 1
    else:
        assert adapt == []
    if arm == "uniform":
        assert {r["set_version"] for r in evals} == {"1"}  # adaptation off: never swapped
    # Rerunning a finished run does nothing.
    again = run(d, arm, 500, "--plot")
    assert "finished already" in again.stderr
    assert rows(d / "episodes.csv") == episodes


@pytest.mark.parametrize("arm", ["continuous", "uniform", "adaptive"])
def test_resume_continues_and_matches_an_uninterrupted_run(tmp_path: Path, arm: str) -> None:
    whole, split = tmp_path / "whole", tmp_path / "split"
    run(whole, arm, 600)
    first = run(split, arm, 600, "--stop-after", "200")
    assert "stopped at step 200 after its checkpoint" in first.stderr and "finished" not in first.stderr
    meta = json.loads((split / "meta.json").read_text())
    assert meta["status"] == "stopped"
    assert json.loads((split / "checkpoint" / "progress.json").read_text())["step"] == 200
    assert [int(r["global_step"]) for r in rows(split / "episodes.csv")] == [200]
    # The same command again (without the stop) resumes from the checkpoint.
    second = run(split, arm, 600)
    assert "resumed at step 200" in second.stderr
    assert "step 100/600" not in second.stderr  # nothing before the checkpoint was redone
    assert json.loads((split / "meta.json").read_text())["status"] == "finished"
    for name in ("episodes.csv", "evals.csv", "adapt.csv"):
        a, b = rows(whole / name), rows(split / name)
        for r in a + b:
            r.pop("wall_time", None)
            # Medians over the session's recent queries, which a reopened session starts
            # afresh: telemetry, not state the run depends on.
            r.pop("reach_p50", None)
            r.pop("resolution_p50", None)
        assert a == b, name
    with np.load(whole / "checkpoint" / "state.npz") as za, np.load(split / "checkpoint" / "state.npz") as zb:
        assert za.files == zb.files
        for f in za.files:
            np.testing.assert_array_equal(za[f], zb[f])


def test_a_run_killed_between_checkpoints_redoes_only_the_lost_steps(tmp_path: Path) -> None:
    """CSV rows written after the last checkpoint belong to steps the resumed run redoes:
    they are dropped, not duplicated."""
    d = tmp_path / "run"
    run(d, "continuous", 600, "--stop-after", "400")
    # A crash after the step-400 checkpoint would have left rows past it; fake one.
    with open(d / "episodes.csv", "a", newline="") as f:
        f.write("600,3,-1.0,200,0,1.0\n")
    run(d, "continuous", 600)
    steps = [int(r["global_step"]) for r in rows(d / "episodes.csv")]
    assert steps == [200, 400, 600]
    assert rows(d / "episodes.csv")[-1]["return"] != "-1.0"


def test_refuses_to_resume_with_different_settings(tmp_path: Path) -> None:
    d = tmp_path / "run"
    run(d, "continuous", 600, "--stop-after", "200")
    cmd = [sys.executable, str(AGENT), *SMALL, "--arm", "continuous", "--total-steps", "600", "--run-dir", str(d), "--lr", "0.001"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2
    assert "options differ" in proc.stderr and "lr" in proc.stderr


def test_full_tree_sizes() -> None:
    sys.path.insert(0, str(AGENT.parent))
    import wolpertinger_td3 as agent

    assert agent.full_tree_sizes(3, 5000) == [1, 9, 73, 585, 4681]
    assert agent.full_tree_sizes(6, 5000) == [1, 65, 4161]
    assert agent.initial_depth(3, 73) == 2 and agent.initial_depth(3, 585) == 3 and agent.initial_depth(6, 65) == 1
    assert agent.initial_depth(1, 15) == 3


def test_a_discrete_action_space_is_refused_before_anything_starts(tmp_path: Path) -> None:
    cmd = [sys.executable, str(AGENT), "--env-id", "CartPole-v1", "--arm", "adaptive", "--run-dir", str(tmp_path / "run")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2
    assert "CartPole-v1: the action space must be a bounded Box; got Discrete(2)" in proc.stderr
    assert not (tmp_path / "run" / "meta.json").exists()
