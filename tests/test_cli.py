"""``torchreps-train`` (torchreps.cli) end to end, in-process and as scripts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchreps
import torchreps.envs
from torchreps import cli
from torchreps.training import load_checkpoint, train

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--iterations", "3", "--samples", "12", "--eval-every", "2", "--eval-contexts", "8"]


def _run(argv, capsys=None):
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr() if capsys is not None else None
    return code, out


def test_a_run_is_self_describing(tmp_path, capsys):
    run = tmp_path / "run"
    code, out = _run([*FAST, "--run-dir", run], capsys)
    assert code == 0, out.err
    for name in ("config.json", "checkpoint.pt", "policy.pt", "curve.png", "curve.json"):
        assert (run / name).is_file(), name
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "creps" and config["samples"] == 12 and config["iterations"] == 3
    assert "done: 3 updates, 36 real episodes" in out.out and str(run / "policy.pt") in out.out
    curve = json.loads((run / "curve.json").read_text())
    assert curve["episodes"] == [12, 24, 36] and len(curve["eval_return"]) == 2  # at 2 and 3


def test_torch_threads_are_set_for_the_run_and_recorded(tmp_path, capsys):
    before = torch.get_num_threads()
    try:
        code, out = _run([*FAST, "--torch-threads", "1", "--run-dir", tmp_path / "run"], capsys)
        assert code == 0, out.err
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["torch_threads"] == 1


def test_resume_uses_the_saved_settings_refuses_contradictions_and_extends(tmp_path, capsys):
    run = tmp_path / "run"
    assert _run([*FAST, "--epsilon", "0.3", "--run-dir", run], capsys)[0] == 0
    code, out = _run(["--resume", run], capsys)
    assert code == 2 and "the run is complete (3 updates)" in out.err
    code, out = _run(["--resume", run, "--iterations", "5", "--epsilon", "0.5"], capsys)
    assert code == 2 and out.err.count("\n") == 1 and "--epsilon (run: 0.3)" in out.err
    code, out = _run(["--resume", run, "--iterations", "5", "--epsilon", "0.3"], capsys)
    assert code == 0, out.err
    assert load_checkpoint(run / "checkpoint.pt")["iteration"] == 5
    assert json.loads((run / "config.json").read_text())["epsilon"] == 0.3
    # the resumed run equals an uninterrupted one with the same settings
    whole = tmp_path / "whole"
    assert _run([*FAST, "--iterations", "5", "--epsilon", "0.3", "--run-dir", whole])[0] == 0
    a = load_checkpoint(run / "checkpoint.pt")["learner"]["policy"]
    b = load_checkpoint(whole / "checkpoint.pt")["learner"]["policy"]
    for key in a:
        torch.testing.assert_close(a[key], b[key])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--task", "nope"], "unknown task name 'nope'; valid names"),
        (["--task-config", "{bad"], "--task-config is not valid JSON"),
        (["--task-config", "[1]"], "--task-config must be a JSON object"),
        (["--task-config", '{"nope": 1}'], "does not fit task"),
        (["--device", "cuda:7"], "CUDA is not available"),
        (["--torch-threads", "-1"], "--torch-threads must be >= 0"),
        (["--resume", "no/such/run"], "no run there"),
        (["--samples", "2"], "needs at least 5 samples"),
        (["--algo", "cmaes", "--samples", "2"], "popsize must be >= 3"),
        (["--algo", "gpreps"], "has none (pass model=..., or use 'gpdirect')"),
        (["--algo", "sequential-hireps"], "needs a sequential task"),
        (
            ["--task", "sequential-toy", "--algo", "sequential-hireps", "--features", "quadratic"],
            "does not use value-function features (it uses RBF features at sample points",
        ),
        (["--algo", "cmaes", "--features", "rbf"], "--algo cmaes does not use value-function"),
    ],
)
def test_user_errors_are_one_line_and_leave_nothing_behind(tmp_path, capsys, argv, message):
    if "cuda" in argv[-1] and torch.cuda.device_count() > 7:
        pytest.skip("this machine has the device")
    run = tmp_path / "run"
    code, out = _run([*FAST, *argv, *([] if "--resume" in argv else ["--run-dir", run])], capsys)
    assert code == 2
    assert out.err.startswith("error: ") and out.err.count("\n") == 1 and message in out.err
    assert "Traceback" not in out.err
    assert not run.exists()


def test_an_existing_run_is_not_overwritten_and_a_damaged_checkpoint_is_reported(tmp_path, capsys):
    run = tmp_path / "run"
    assert _run([*FAST, "--run-dir", run], capsys)[0] == 0
    code, out = _run([*FAST, "--run-dir", run], capsys)
    assert code == 2 and f"continue it with --resume {run}" in out.err
    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")  # the previous one is still good
    with pytest.warns(torchreps.warnings.CheckpointWarning, match="previous checkpoint"):
        code, out = _run(["--resume", run, "--iterations", "4"], capsys)
    assert code == 0, out.err
    assert load_checkpoint(run / "checkpoint.pt")["iteration"] == 4  # 2 (previous) + 2
    for name in ("checkpoint.pt", "checkpoint.pt.prev"):
        (run / name).write_bytes(b"not a checkpoint")
    code, out = _run(["--resume", run, "--iterations", "5"], capsys)
    assert code == 2 and "checkpoint.pt cannot be read" in out.err and "no header" in out.err


@pytest.mark.parametrize("algo", ["sequential-hireps", "reps"])
def test_sequential_tasks_run_per_step_or_open_loop(tmp_path, capsys, algo):
    run = tmp_path / "run"
    argv = ["--task", "sequential-toy", "--algo", algo, "--hireps.num-options", "2", *FAST]
    code, out = _run([*argv, "--samples", "20", "--run-dir", run], capsys)
    assert code == 0, out.err
    policy = torchreps.load_policy(run / "policy.pt")
    metrics = cli.evaluate(
        cli.OpenLoopTask(torchreps.envs.make("sequential-toy"))
        if algo == "reps"
        else torchreps.envs.make("sequential-toy"),
        policy,
        8,
        0,
    )
    assert set(metrics) >= {"return"}


def test_saved_policy_round_trip_and_evaluate_script(tmp_path):
    run = tmp_path / "run"
    assert _run([*FAST, "--algo", "hireps", "--hireps.num-options", "3", "--run-dir", run])[0] == 0
    policy = torchreps.load_policy(run / "policy.pt")
    state = load_checkpoint(run / "checkpoint.pt")["learner"]["policy"]
    assert policy.num_options >= 1
    for key, value in policy.state_dict().items():
        torch.testing.assert_close(value, state[key])
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "evaluate.py"), str(run), "--contexts", "8"],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["algo"] == "hireps" and "return" in summary
    with pytest.raises(ValueError, match=r"expected .torchreps\.policy"):
        torchreps.load_policy(run / "checkpoint.pt")


def test_stop_request_ends_after_the_update_with_a_checkpoint(tmp_path):
    task = torchreps.envs.make("linear-quadratic")
    learner = torchreps.ContextualREPS(2, 3)
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) >= 2

    history = train(
        learner, task, 10, 20, checkpoint_path=tmp_path / "c.pt", checkpoint_every=5, stop=stop
    )
    assert len(history) == 2 and history[-1]["episodes"] == 40
    assert load_checkpoint(tmp_path / "c.pt")["iteration"] == 2  # saved although not due
    flag = cli._StopFlag()
    flag._handle(2, None)
    assert flag()
    with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C stops at once
        flag._handle(2, None)


def test_console_script_and_script_are_the_same_program():
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), "--help"],
        check=True,
        capture_output=True,
        text=True,
        timeout=120,
    )
    for name in torchreps.learners.registered():
        assert name in done.stdout
    assert "--hireps.num-options" in done.stdout and "--resume" in done.stdout


def test_mujoco_run_writes_a_video_of_the_greedy_policy(tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["--task", "hockey", "--iterations", "1", "--samples", "10", "--eval-contexts", "4"]
    code, out = _run([*argv, "--run-dir", run], capsys)
    assert code == 0, out.err
    if "no video: offscreen rendering unavailable" in out.out:
        pytest.skip("no offscreen OpenGL context on this machine (e.g. Debian's libegl1)")
    assert (run / "episode.gif").stat().st_size > 1000
    assert "median_miss" in out.out and f"video: {run / 'episode.gif'}" in out.out


def test_mixture_policies_are_evaluated_option_by_option(tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["--task", "tetherball", "--algo", "hireps", "--hireps.num-options", "3"]
    argv += ["--iterations", "2", "--samples", "15", "--eval-contexts", "2", "--no-video"]
    code, out = _run([*argv, "--run-dir", run], capsys)
    assert code == 0, out.err
    assert "options (greedy, each on its own): 0: π" in out.out and "winding" in out.out
    task, policy = torchreps.envs.make("tetherball"), torchreps.load_policy(run / "policy.pt")
    options = cli.evaluate_options(task, policy, 2, 0)
    assert len(options) == policy.num_options
    assert sum(o["prior"] for o in options) == pytest.approx(1.0)
    for o, values in enumerate(options):  # each option's own mean movement, executed
        alone = task.rollout(task.sample_contexts(1), policy.option_means(1)[:, o])
        assert values["winding"] == float(alone["winding"][0])
        assert values["return"] == pytest.approx(float(alone["return"][0]))
    assert cli.evaluate_options(task, torchreps.REPS(task.param_dim).policy, 2, 0) == []


def test_open_loop_sequential_hockey_reports_the_zones_reached():
    task = cli.OpenLoopTask(torchreps.envs.make("sequential-hockey", shot_duration=1.5))
    s = task.sample_contexts(6, generator=torch.Generator().manual_seed(0))
    omega = task.initial_params().expand(6, -1)
    metrics = task.metrics(s, omega)
    rates = [metrics[f"zone{z}_rate"] for z in (1, 2, 3)]
    assert 0 <= sum(rates) <= 1
    expected = sum(z * r for z, r in zip((1, 2, 3), rates, strict=True))
    assert metrics["final_reward"] == pytest.approx(expected)
    assert metrics["return"] == pytest.approx(float(task.evaluate(s, omega).mean()))


def test_videos_every_k_updates(tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["--task", "hockey", "--iterations", "2", "--samples", "10", "--eval-contexts", "4"]
    code, out = _run([*argv, "--video-every", "1", "--run-dir", run], capsys)
    assert code == 0, out.err
    if "no video: offscreen rendering unavailable" in out.out:
        pytest.skip("no offscreen OpenGL context on this machine (e.g. Debian's libegl1)")
    assert (run / "videos" / "episode_0001.gif").stat().st_size > 1000
    assert not (run / "videos" / "episode_0002.gif").exists()  # the last one is episode.gif
    assert (run / "episode.gif").is_file()


def test_step_size_control_reaches_the_learner_and_old_runs_resume_without_it(tmp_path, capsys):
    run = tmp_path / "run"
    code, out = _run([*FAST, "--step-size-control", "none", "--run-dir", run], capsys)
    assert code == 0, out.err
    assert json.loads((run / "config.json").read_text())["step_size_control"] == "none"
    args = cli.Args(algo="reps", step_size_control="none")
    task = torchreps.envs.make("linear-quadratic")
    assert cli.make_learner(args, task).step_size_control == "none"
    assert cli.make_learner(cli.Args(), task).step_size_control == "path"
    # a run saved before the setting existed was trained with the seed paper's update
    config = json.loads((run / "config.json").read_text())
    del config["step_size_control"]
    (run / "config.json").write_text(json.dumps(config))
    resumed, _, resuming = cli.resolve_run(cli.Args(resume=str(run)), ["--resume", str(run)])
    assert resuming and resumed.step_size_control == "none"
    argv = ["--resume", str(run), "--step-size-control", "path"]
    given = cli.Args(resume=str(run), step_size_control="path")
    assert cli.resolve_run(given, argv)[0].step_size_control == "path"
