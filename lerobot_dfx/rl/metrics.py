"""The metrics of a finetune run: every evaluation row as JSONL (all keys) and CSV (a fixed column set)."""

from __future__ import annotations

import csv
import json
from pathlib import Path


class MetricsLog:
    """Metrics as JSONL (every row) and CSV (a fixed column set) in the run folder."""

    COLUMNS = ("env_steps", "wall_s", "eval_success_rate", "eval_success_lo", "eval_success_hi", "eval_return",
               "train_success_rate", "q_action_loss", "q_noise_loss", "actor_loss", "temperature", "entropy",
               "q_mean", "q_std_heads", "residual_abs", "residual_at_bound", "bcsr_win_rate", "chosen_index_mean",
               "env_faults", "eval_env_faults", "e3b_dynamics_loss", "e3b_inverse_loss", "p2e_dynamics_loss", "updates")

    def __init__(self, directory: Path, rows: list[dict] | None = None):
        """rows: a resumed run's rows up to its checkpoint; the files are rewritten with them (later rows, written
        after the checkpoint by the run that crashed, are dropped: they are made again)."""
        self.jsonl = (directory / "metrics.jsonl").open("w")
        self.csv_file = (directory / "metrics.csv").open("w", newline="")
        self.csv = csv.DictWriter(self.csv_file, fieldnames=self.COLUMNS, extrasaction="ignore")
        self.csv.writeheader()
        self.rows: list[dict] = []
        for row in rows or []:
            self.write(row)

    def write(self, row: dict) -> None:
        self.rows.append(row)
        self.jsonl.write(json.dumps(row) + "\n")
        self.jsonl.flush()
        self.csv.writerow(row)
        self.csv_file.flush()

    def close(self):
        self.jsonl.close()
        self.csv_file.close()
