"""Files the project writes: tagged, digested, atomic; damaged files never load silently."""

from __future__ import annotations

import json
import re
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


_KILLED_RUNS = textwrap.dedent(
    """
    import json, os, signal, sys, time
    import torch

    torch.set_num_threads(1)  # no thread pool: safe to fork
    import torchreps, torchreps.envs
    from torchreps.training import load_checkpoint, train

    def run(ckpt):
        learner = torchreps.ContextualREPS(2, 3, history=2)
        task = torchreps.envs.make("linear-quadratic")
        train(learner, task, 12, 30, seed=5, checkpoint_path=ckpt)
        return learner.policy.state_dict()

    def in_child(fn):
        pid = os.fork()
        if pid == 0:
            try:
                fn()
            finally:
                os._exit(0)
        return pid

    folder = sys.argv[1]
    start = time.perf_counter()
    reference = run(os.path.join(folder, "reference.ckpt"))
    duration = time.perf_counter() - start
    rng = torch.Generator().manual_seed(7)
    killed_at = []
    for k in range(20):
        ckpt, out = (os.path.join(folder, f"{k}.{ext}") for ext in ("ckpt", "pt"))
        pid = in_child(lambda: run(ckpt))
        time.sleep(1.2 * duration * float(torch.rand((), generator=rng)))
        os.kill(pid, signal.SIGKILL)  # no cleanup, no handler
        os.waitpid(pid, 0)
        done = load_checkpoint(ckpt, fallback=True)["iteration"] if os.path.exists(ckpt) else 0
        killed_at.append(done)
        pid = in_child(lambda: torch.save(run(ckpt), out))
        assert os.waitpid(pid, 0)[1] == 0, f"resumed run {k} failed"
        resumed = torch.load(out)
        for key in reference:
            torch.testing.assert_close(resumed[key], reference[key], rtol=0, atol=0)
    print(json.dumps(killed_at))
    """
)


def test_runs_killed_at_random_points_resume_to_the_uninterrupted_result(tmp_path):
    """20 runs, each SIGKILLed at a random moment (between updates, inside one, or while its
    checkpoint is written) and then resumed, end exactly where the uninterrupted run ends.

    The runs are forked from one single-threaded process, so the 20 kills cost no interpreter
    start-ups; the kill points are reported so that the test cannot pass on runs that were
    never interrupted."""
    script = tmp_path / "runs.py"
    script.write_text(_KILLED_RUNS)
    done = subprocess.run(
        [sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    killed_at = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(killed_at) == 20
    assert sum(0 < k < 12 for k in killed_at) >= 10, killed_at  # most kills mid-run
