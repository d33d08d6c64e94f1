"""The result scripts run end to end (tiny settings) and print their JSON summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CASES = {
    "hockey_comparison.py": (
        [
            "--gpreps-updates",
            "1",
            "--initial-samples",
            "5",
            "--model-free-updates",
            "1",
            "--samples",
            "5",
            "--test-contexts",
            "4",
        ],
        {"GPREPS", "GP direct", "REPS", "CrKR"},
    ),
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


def _sequential_script():
    import importlib.util

    path = ROOT / "scripts" / "sequential_hockey_comparison.py"
    spec = importlib.util.spec_from_file_location("sequential_hockey_comparison", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_sequential_hockey_script_names_a_bad_feature_or_covariance_choice():
    script = _sequential_script()
    with pytest.raises(ValueError, match="value_features"):
        script.main(script.Args(value_features="splines"))
    with pytest.raises(ValueError, match="hireps_covariance"):
        script.main(script.Args(hireps_covariance="sample"))
