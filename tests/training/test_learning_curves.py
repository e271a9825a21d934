"""`cfswarm learning-curves`: seeds of one configuration plotted as one arm (mean and range, the paper's Fig. 6),
and the figures that tell whether two arms separate. Hand-written run folders: no training."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, replace

import pytest

from cfswarm.deploy.cli import main
from cfswarm.policy.reporting import RunFigures, comparison, group_by_arm
from cfswarm.policy.train import TrainConfig

ABLATION = TrainConfig(scenario="A3T3O0", map_mode="ground_truth", episode_length=50, total_steps=8_000)


def history(level: float, steps: int = 8_000, every: int = 800) -> list[dict[str, float]]:
    """Rows as the trainer logs them: training figures every round, an evaluation every other round."""
    rows = []
    for index, step in enumerate(range(every, steps + 1, every)):
        r_avg = level + 0.001 * index
        row = {"step": step, "updates": step // 8, "steps_per_s": 100.0, "train_r_avg": r_avg - 0.01}
        row |= {"train_return": 50 * (r_avg - 0.01), "train_d_final": 0.8, "train_cr_aa": 0.0, "train_cr_ao": 0.0}
        if index % 2:
            row |= {"eval_r_avg": r_avg, "eval_return": 50 * r_avg, "eval_d_final": 1 - r_avg}
            row |= {"eval_cr_aa": 0.01, "eval_cr_ao": 0.0}
        rows.append(row)
    return rows


def write_run(folder, config: TrainConfig, rows) -> str:
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(asdict(config)))
    with (folder / "metrics.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, list(dict.fromkeys(key for row in rows for key in row)))
        writer.writeheader()
        writer.writerows(rows)
    return str(folder)


def test_runs_that_differ_only_in_seed_are_one_arm_named_by_what_the_arms_differ_in():
    soft, flat = ABLATION, replace(ABLATION, encoder="flatten")
    configs = {
        "s1": asdict(soft),
        "f1": asdict(flat),
        "s2": asdict(replace(soft, seed=2)),
        "f2": asdict(replace(flat, seed=2)),
    }
    assert group_by_arm(configs) == {"encoder = softargmax": ["s1", "s2"], "encoder = flatten": ["f1", "f2"]}
    assert group_by_arm({"s1": configs["s1"], "s2": configs["s2"]}) == {"encoder = softargmax": ["s1", "s2"]}
    longer = {"s1": configs["s1"], "long": asdict(replace(soft, total_steps=16_000))}
    assert list(group_by_arm(longer)) == ["total_steps = 8000", "total_steps = 16000"]


def test_a_runs_figures_are_its_last_evaluation_and_the_mean_of_its_last_quarter():
    figures = RunFigures.of("run", 1, history(0.3))
    # evaluations at 1600, 3200, 4800, 6400, 8000 (index 1, 3, ..., 9); the last quarter starts at 6000
    assert figures.final["r_avg"] == pytest.approx(0.309)
    assert figures.late["r_avg"] == pytest.approx((0.307 + 0.309) / 2)
    assert figures.late["collisions"] == pytest.approx(0.01)
    # the quarter is of the evaluated steps: rows logged after the last evaluation do not empty it
    assert RunFigures.of("stopped", 1, history(0.3, steps=2_400)).late["r_avg"] == pytest.approx(0.301)
    assert figures.wall_s == pytest.approx(80.0) and figures.updates_per_s == pytest.approx(12.5)
    with pytest.raises(ValueError, match="no evaluation"):
        RunFigures.of("early", 1, history(0.3, steps=800))


def test_the_command_plots_the_arms_and_says_whether_their_seeds_separate(tmp_path, capsys):
    flat = replace(ABLATION, encoder="flatten")
    runs = [
        write_run(tmp_path / "soft1", ABLATION, history(0.40)),
        write_run(tmp_path / "soft2", replace(ABLATION, seed=2), history(0.42, steps=6_400)),  # stopped early
        write_run(tmp_path / "flat1", flat, history(0.30)),
        write_run(tmp_path / "flat2", replace(flat, seed=2), history(0.33)),
    ]
    assert main(["learning-curves", *runs, "--out", str(tmp_path / "fig6.png")]) == 0
    printed = capsys.readouterr().out
    assert (tmp_path / "fig6.png").stat().st_size > 10_000
    assert "encoder = softargmax: 2 run(s)" in printed and "encoder = flatten: 2 run(s)" in printed
    assert "soft2: 6400 steps, 800 updates, 1.1 min since its last start (12.50 updates/s)" in printed
    assert (
        "r_avg: encoder = softargmax 0.417 [0.408, 0.426]; encoder = flatten 0.323 [0.308, 0.338]: separate; "
        "encoder = softargmax minus encoder = flatten, seed by seed: +0.100, +0.088" in printed
    )
    collisions = [line for line in printed.splitlines() if line.strip().startswith("collisions:")]
    assert ": overlap; " in collisions[0] and collisions[0].endswith("+0.000, +0.000")  # equal rates do not separate


def test_arms_whose_seeds_interleave_overlap():
    soft = [RunFigures.of(f"soft{seed}", seed, history(level)) for seed, level in ((1, 0.40), (2, 0.42))]
    flat = [RunFigures.of(f"flat{seed}", seed, history(level)) for seed, level in ((2, 0.41), (1, 0.30))]
    lines = comparison({"softargmax": soft, "flatten": flat})
    assert lines[1] == (
        "     r_avg: softargmax 0.418 [0.408, 0.428]; flatten 0.363 [0.308, 0.418]: overlap; "
        "softargmax minus flatten, seed by seed: +0.100, +0.010"
    )
    assert ": separate; " in comparison({"softargmax": soft, "flatten": flat[1:]})[1]  # without the close seed


def test_a_folder_that_is_not_an_evaluated_run_is_refused_by_name(tmp_path, capsys):
    run = write_run(tmp_path / "early", ABLATION, history(0.3, steps=800))
    assert main(["learning-curves", run, "--out", str(tmp_path / "x.png")]) == 2
    assert f"{run} is not a training run folder with evaluations" in capsys.readouterr().out
    assert main(["learning-curves", str(tmp_path / "missing"), "--out", str(tmp_path / "x.png")]) == 2
    evaluated = write_run(tmp_path / "evaluated", ABLATION, history(0.3))  # first evaluation at 1600 steps
    assert main(["learning-curves", evaluated, "--until", "1599", "--out", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()
