"""`lfrl train --tensorboard`: TensorBoard's own reader finds metrics.csv's scalars in the event file."""

import csv
import math
import subprocess

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def _train(lfrl_bin, tmp_path):
    (tmp_path / "c.toml").write_text("[dqn]\nmetrics_interval = 500\nlearning_starts = 1000\n")
    subprocess.run(
        [str(lfrl_bin), "train", "--env", "env2", "--steps", "3000", "--config", "c.toml", "--run-dir", "r",
         "--eval-episodes", "0", "--quiet", "--tensorboard"],
        cwd=tmp_path, check=True, capture_output=True,
    )
    return tmp_path / "r"


def test_the_event_file_holds_metrics_csv_and_the_episodes(lfrl_bin, tmp_path):
    run = _train(lfrl_bin, tmp_path)
    # Keep every scalar (the default keeps a sample of 1000 per tag).
    events = EventAccumulator(str(run / "tensorboard" / "env2"), size_guidance={"scalars": 0})
    events.Reload()
    tags = set(events.Tags()["scalars"])

    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    columns = [c for c in rows[0] if c != "global_step"]
    assert "losses/td_loss" in columns
    for column in columns:
        want = [(int(r["global_step"]), float(r[column])) for r in rows if r[column] != ""]
        assert want, column
        assert column in tags, (column, tags)
        got = [(e.step, e.value) for e in events.Scalars(column)]
        # Steps equal; values equal as float32 (the file's simple_value), to the CSV's decimals.
        assert [s for s, _ in got] == [s for s, _ in want], column
        for (_, value), (_, csv_value) in zip(got, want):
            assert math.isclose(value, csv_value, rel_tol=1e-6, abs_tol=1e-9), (column, value, csv_value)

    with open(run / "episodes-env2.csv", newline="") as f:
        episodes = list(csv.DictReader(f))
    returns = events.Scalars("charts/episodic_return")
    lengths = events.Scalars("charts/episodic_length")
    assert [e.step for e in returns] == [int(e["global_step"]) for e in episodes]
    assert [e.value for e in lengths] == [float(e["length"]) for e in episodes]
    for event, episode in zip(returns, episodes):
        assert abs(event.value - float(episode["episodic_return"])) <= 0.005
