"""The result scripts run end to end (tiny settings) and print their JSON summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "tetherball_options.py": (["--seeds", "1", "--iterations", "1"], {"both_found", "seeds"}),
    "sequential_hockey_comparison.py": (
        ["--iterations", "1", "--episodes", "6", "--test-episodes", "4"],
        {"hireps", "episodic_reps", "initial"},
    ),
}


@pytest.mark.parametrize("script", sorted(CASES))
def test_result_script_runs(tmp_path, script):
    args, keys = CASES[script]
    cmd = [sys.executable, str(ROOT / "scripts" / script), *args, "--out", str(tmp_path)]
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600)
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert keys <= set(summary)
    assert any(tmp_path.iterdir())  # results written


def test_a_two_seed_sweep_on_ray_gives_the_numbers_of_the_run_in_process(tmp_path):
    pytest.importorskip("ray", reason="Ray missing: pip install 'torchreps[distributed]'")
    script = ROOT / "scripts" / "tetherball_options.py"
    runs = {}
    for how, extra in (("local", []), ("ray", ["--ray"])):
        out = tmp_path / how
        cmd = [sys.executable, str(script), "--seeds", "2", "--iterations", "1", *extra]
        subprocess.run([*cmd, "--out", str(out)], check=True, capture_output=True, timeout=600)
        runs[how] = json.loads((out / "options.json").read_text())["runs"]
    assert [r["seed"] for r in runs["ray"]] == [0, 1]
    assert runs["ray"] == runs["local"]  # every option's winding and return, every seed


def test_sequential_hockey_script_names_a_bad_feature_or_covariance_choice(load_script):
    script = load_script("sequential_hockey_comparison.py")
    with pytest.raises(ValueError, match="value_features"):
        script.main(script.Args(value_features="splines"))
    with pytest.raises(ValueError, match="hireps_covariance"):
        script.main(script.Args(hireps_covariance="sample"))
    with pytest.raises(ValueError, match="reps_covariance"):
        script.main(script.Args(reps_covariance="sample"))


def test_hockey_comparison_runs_the_model_free_learners_to_a_number_of_episodes(tmp_path):
    """End to end at tiny settings: --model-free-episodes sets the model-free learners' real
    episodes (rounded up to whole updates of --samples) and the table's episodes to match
    GPREPS come from those curves."""
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "hockey_comparison.py"),
        *("--gpreps-updates", "1", "--initial-samples", "5", "--samples", "5"),
        *("--model-free-episodes", "8", "--test-contexts", "4", "--out", str(tmp_path)),
        *("--gpreps-value-features", "rbf"),
    ]
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=600)
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    saved = json.loads((tmp_path / "curves.json").read_text())
    runs, target = saved["runs"], saved["mean"]["GPREPS"]["median_miss"][-1]
    for name in ("REPS", "CrKR"):
        assert runs[name][0]["episodes"] == [0, 5, 10]  # ceil(8 / 5) updates of 5
        assert summary[name]["episodes"] == 10
        curve = runs[name][0]
        matched = [
            e for e, m in zip(curve["episodes"], curve["median_miss"], strict=True) if m <= target
        ]
        assert summary[name]["episodes_to_match_gpreps"] == (matched[0] if matched else None)
    assert set(summary) >= {"GPREPS", "GP direct", "REPS", "CrKR"}
    assert summary["GPREPS"]["episodes"] == 5
    assert any(tmp_path.glob("curves.png"))


def test_hockey_comparison_rejects_bad_episode_counts(load_script):
    script = load_script("hockey_comparison.py")
    with pytest.raises(ValueError, match="model_free_episodes"):
        script.main(script.Args(model_free_episodes=0))
    with pytest.raises(ValueError, match="samples"):
        script.main(script.Args(samples=0))
    with pytest.raises(ValueError, match="gpreps_value_features"):
        script.value_features("cubic")
    assert isinstance(script.value_features("rbf"), script.RBFFeatures)


def test_hockey_comparison_runs_only_the_learners_asked_for(load_script, tmp_path, capsys):
    """--learners REPS: one learner's curves and table row, no episodes-to-match column (it
    needs GPREPS); an empty selection is refused."""
    script = load_script("hockey_comparison.py")
    args = script.Args(
        learners=("REPS",), model_free_updates=1, samples=3, test_contexts=2, out=str(tmp_path)
    )
    curves = script.main(args)
    assert set(curves) == {"REPS"}
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(summary) == {"bench", "seeds", "REPS"}
    assert summary["REPS"]["episodes_to_match_gpreps"] is None
    with pytest.raises(ValueError, match="learners"):
        script.main(script.Args(learners=()))


def test_hockey_comparison_evaluates_at_the_interval_given(load_script):
    """--eval-every 6 with 3 episodes per update: the curve holds the start, the updates that
    cross 6 and 12 episodes and the last one, and nothing in between."""
    script = load_script("hockey_comparison.py")
    task = script.envs.make("hockey")
    test = task.sample_contexts(2, generator=script.torch.Generator().manual_seed(1))
    args = script.Args(samples=3, model_free_updates=5, eval_every=6)
    learner, updates, samples, every = script.learners(task, args, 0)["REPS"]
    assert (updates, samples, every) == (5, 3, 6)
    curve = script.run("REPS", learner, task, updates, samples, test, 0, True, every)
    assert curve["episodes"] == [0, 6, 12, 15]
    assert all(len(curve[key]) == 4 for key in script.METRICS)
    with pytest.raises(ValueError, match="eval_every"):
        script.main(script.Args(eval_every=0))


def test_sequential_hockey_learners_share_the_chosen_exploration(load_script):
    """Both learners start from the same exploration: the task's shaped_exploration_cov() by
    default (one block per shot for the 42-dimensional vector), diag(exploration_std²) with
    "isotropic"; the options take the chosen covariance estimate ("guarded" by default)."""
    script = load_script("sequential_hockey_comparison.py")
    from torchreps import envs

    task = envs.make("sequential-hockey", shot_duration=0.1)
    flat = torch.diag(task.exploration_std() ** 2)
    shaped = task.shaped_exploration_cov()
    for args, cov, estimate in (
        (script.Args(), shaped, "guarded"),
        (
            script.Args(exploration="isotropic", hireps_covariance="reliability"),
            flat,
            "reliability",
        ),
    ):
        seq, epi = script.make_learners(args, task, seed=0)
        for step in seq.policy:
            (option,) = step.options
            torch.testing.assert_close(option.cov, cov)
            assert option.covariance_estimate == estimate
        torch.testing.assert_close(epi.policy.cov, torch.block_diag(cov, cov, cov))
        assert epi.policy.covariance_estimate == "reliability"
    _, epi = script.make_learners(script.Args(reps_covariance="guarded"), task, seed=0)
    assert epi.policy.covariance_estimate == "guarded"
    with pytest.raises(ValueError, match="exploration"):
        script.main(script.Args(exploration="wide"))


@pytest.mark.parametrize("sigma", [0.1, 0.0])
def test_sequential_hockey_learners_train_on_the_blurred_zones_and_are_scored_on_the_zones(
    load_script, monkeypatch, sigma
):
    """With --zone-smoothing σ both learners are told the blurred final reward
    (smoothed_zone_reward of where the target ends; σ = 0: the zones), and the greedy scores
    pay the zones."""
    script = load_script("sequential_hockey_comparison.py")
    from torchreps.envs.sequential_hockey import smoothed_zone_reward, zone_reward

    told, scored = {"hireps": [], "reps": []}, []
    make = script.make_learners

    def spying_learners(args, task, seed):
        seq, epi = make(args, task, seed)
        tell, step, run = seq.tell, epi.step, seq.run_episodes

        def seq_tell(contexts, params, rewards, next_contexts, final_rewards):
            told["hireps"].append((next_contexts[-1], final_rewards))
            return tell(contexts, params, rewards, next_contexts, final_rewards)

        def epi_step(task, n, generator):
            told["reps"].append(task.task.zone_smoothing)
            return step(task, n, generator)

        def seq_run(task, n, generator=None, explore=True):
            out = run(task, n, generator, explore)
            if not explore:
                scored.append((out["next_contexts"][-1], out["final_rewards"]))
            return out

        monkeypatch.setattr(seq, "tell", seq_tell)
        monkeypatch.setattr(epi, "step", epi_step)
        monkeypatch.setattr(seq, "run_episodes", seq_run)
        return seq, epi

    monkeypatch.setattr(script, "make_learners", spying_learners)
    args = script.Args(
        iterations=1, episodes=6, test_episodes=3, shot_duration=0.3, zone_smoothing=sigma
    )
    script.run_seed(args, seed=0)
    ((end, final),) = told["hireps"]
    torch.testing.assert_close(final, smoothed_zone_reward(end, sigma))
    assert told["reps"] == [sigma]
    assert scored and all(torch.equal(f, zone_reward(e)) for e, f in scored)
    with pytest.raises(ValueError, match="zone_smoothing"):
        script.main(script.Args(zone_smoothing=-0.1))


def test_sequential_hockey_option_speeds_start_one_option_per_speed(load_script):
    """--option-speeds v_1 … v_O gives every shot O options, option o starting at the task's
    aimed shot at the start box's centre with mallet speed v_o (no context dependence yet),
    each with the chosen initial exploration; without it, --options options."""
    script = load_script("sequential_hockey_comparison.py")
    from torchreps import envs

    task = envs.make("sequential-hockey", shot_duration=0.1)
    low, high = task.context_low, task.context_high
    centre = tuple(0.5 * (lo + hi) for lo, hi in zip(low, high, strict=True))
    speeds = (2.0, 2.5)
    seq, _ = script.make_learners(script.Args(option_speeds=speeds, options=5), task, seed=0)
    for step in seq.policy:
        assert step.num_options == len(speeds)
        for option, speed in zip(step.options, speeds, strict=True):
            torch.testing.assert_close(option.a, task.aimed_params(centre, speed))
            torch.testing.assert_close(option.A, torch.zeros_like(option.A))
            torch.testing.assert_close(option.cov, task.shaped_exploration_cov())
    seq, _ = script.make_learners(script.Args(options=2), task, seed=0)
    assert all(step.num_options == 2 for step in seq.policy)
    with pytest.raises(ValueError, match="option_speeds"):
        script.main(script.Args(option_speeds=(2.2, 0.0)))


def test_sequential_hockey_option_epsilon_reaches_time_indexed_hireps(load_script):
    """--option-epsilon is time-indexed HiREPS's bound on each shot's marginal over options
    (None, the default, the seed paper's M-step; then the gating is refitted)."""
    script = load_script("sequential_hockey_comparison.py")
    from torchreps import envs

    task = envs.make("sequential-hockey", shot_duration=0.1)
    seq, _ = script.make_learners(script.Args(option_speeds=(2.2, 2.6)), task, seed=0)
    assert seq.option_epsilon is None and seq.fit_gating
    held = script.Args(option_speeds=(2.2, 2.6), option_epsilon=0.02)
    seq, _ = script.make_learners(held, task, seed=0)
    assert seq.option_epsilon == 0.02 and not seq.fit_gating
