"""Files the project writes: tagged, digested, atomic; damaged files never load silently."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import warnings

import pytest
import torch

import torchreps
import torchreps.envs
from torchreps import io as tio
from torchreps.training import load_checkpoint, train

FORMAT = "torchreps.test/1"


def _damaged(data: bytes, how: str, rng: torch.Generator) -> bytes:
    if how == "empty":
        return b""
    if how == "truncated":
        return data[: len(data) * 2 // 3]
    if how == "random":
        noise = torch.randint(0, 256, (len(data),), generator=rng, dtype=torch.uint8)
        return noise.numpy().tobytes()
    flipped = bytearray(data)  # 64 flipped bytes in the payload
    header = data.index(b"\n") + 1
    for i in torch.randint(header, len(data), (64,), generator=rng).tolist():
        flipped[i] ^= 0xFF
    return bytes(flipped)


@pytest.mark.parametrize("how", ["empty", "truncated", "random", "flipped"])
def test_damaged_files_raise_one_clear_error_naming_the_file(tmp_path, how):
    path = tmp_path / "x.pt"
    tio.save(path, {"a": torch.arange(1000.0), "b": "text"}, FORMAT)
    path.write_bytes(_damaged(path.read_bytes(), how, torch.Generator().manual_seed(0)))
    with pytest.raises(tio.FileFormatError, match=re.escape(str(path))):
        tio.load(path, FORMAT)


def test_round_trip_foreign_formats_and_the_previous_file(tmp_path):
    path = tmp_path / "x.pt"
    tio.save(path, {"v": 1}, FORMAT)
    tio.save(path, {"v": 2}, FORMAT)
    assert tio.load(path, FORMAT) == {"v": 2}
    assert tio.load(tio.previous(path), FORMAT) == {"v": 1}
    with pytest.raises(tio.FileFormatError, match=r"expected 'torchreps\.other/1'"):
        tio.load(path, "torchreps.other/1")
    torch.save({"v": 3}, path)  # a plain torch file is not one of ours
    with pytest.raises(tio.FileFormatError, match="no header"):
        tio.load(path, FORMAT)


def test_gp_model_files_are_checked(tmp_path):
    from torchreps.models import GPForwardModel

    g = torch.Generator().manual_seed(0)
    X = torch.rand(30, 2, dtype=torch.float64, generator=g)
    model = GPForwardModel(max_iter=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X, X.sin())
    path = tmp_path / "gp.pt"
    model.save(path)
    torch.testing.assert_close(GPForwardModel.load(path).predict(X)[0], model.predict(X)[0])
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(tio.FileFormatError, match="truncated"):
        GPForwardModel.load(path)


def test_a_damaged_latest_checkpoint_falls_back_to_the_previous_one(tmp_path):
    task = torchreps.envs.make("linear-quadratic")
    ckpt = tmp_path / "c.pt"
    whole = torchreps.ContextualREPS(2, 3)
    train(whole, task, 5, 20, seed=3)
    run = torchreps.ContextualREPS(2, 3)
    train(run, task, 4, 20, seed=3, checkpoint_path=ckpt)
    ckpt.write_bytes(_damaged(ckpt.read_bytes(), "flipped", torch.Generator().manual_seed(1)))
    resumed = torchreps.ContextualREPS(2, 3)
    with pytest.warns(torchreps.warnings.CheckpointWarning, match="previous checkpoint"):
        history = train(resumed, task, 5, 20, seed=3, checkpoint_path=ckpt)
    assert len(history) == 2  # from update 3 (the previous checkpoint) to 5
    torch.testing.assert_close(resumed.policy.a, whole.policy.a)
    assert load_checkpoint(ckpt)["iteration"] == 5


_KILLED_RUN = textwrap.dedent(
    """
    import sys, torch, torchreps, torchreps.envs
    from torchreps.training import train
    task = torchreps.envs.make("linear-quadratic")
    learner = torchreps.ContextualREPS(2, 3, history=2)
    train(learner, task, 12, 30, seed=5, checkpoint_path=sys.argv[1])
    torch.save(learner.policy.state_dict(), sys.argv[2])
    """
)


def test_runs_killed_at_random_points_resume_to_the_uninterrupted_result(tmp_path):
    """SIGKILL (no cleanup, no handler) at random moments of a run, then resume, five times."""
    script = tmp_path / "run.py"
    script.write_text(_KILLED_RUN)
    ref, out = tmp_path / "ref.pt", tmp_path / "out.pt"
    subprocess.run(
        [sys.executable, str(script), str(tmp_path / "ref.ckpt"), str(ref)], check=True, timeout=300
    )
    ckpt = tmp_path / "killed.ckpt"
    rng = torch.Generator().manual_seed(7)
    for _ in range(5):
        proc = subprocess.Popen([sys.executable, str(script), str(ckpt), str(out)])
        delay = 2.0 + 3.0 * float(torch.rand((), generator=rng))
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
    subprocess.run([sys.executable, str(script), str(ckpt), str(out)], check=True, timeout=300)
    a, b = torch.load(ref), torch.load(out)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
