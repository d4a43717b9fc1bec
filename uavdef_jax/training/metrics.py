"""Rows of `metrics.csv`: one per chunk of iterations, flat ``name -> number``."""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from uavdef_jax.env.reward import OUTCOME_NAMES
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES
from uavdef_jax.files import fsync_file, write_text_atomically

# Columns that measure the machine, not the learning; they differ between equal runs.
TIMING_COLUMNS = ("wall_time_s", "env_steps_per_s", "updates_per_s")
NETWORKS = ("actor", "critic", "target_actor", "target_critic")
# PPO's losses and diagnostics, the means over a chunk's updates (`agents.ppo.LossMetrics`).
PPO_LOSSES = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


def chunk_row(metrics: Any) -> dict[str, float]:
    """Learning metrics of one chunk from `IterationMetrics` (or PPO's
    `PPOIterationMetrics`) stacked over its iterations."""
    m = jax.tree.map(lambda x: np.asarray(x, np.float64), metrics)
    episodes = m.episodes.sum()
    updates = m.updates.sum()
    outcomes = m.outcomes.sum(axis=0)  # [guidance, outcome]

    def per_episode(total):
        return float(total / episodes) if episodes else float("nan")

    def per_update(total):
        return float(total / updates) if updates else float("nan")

    row = {
        "episodes_in_chunk": int(episodes),
        "return_mean": per_episode(m.return_sum.sum()),
        "success_rate": per_episode(outcomes[:, 1].sum()),
        "episode_length_mean": per_episode(m.length_sum.sum()),
    }
    for code, name in enumerate(OUTCOME_NAMES):
        if code:
            row[f"outcome/{name}"] = per_episode(outcomes[:, code].sum())
    for law, law_name in enumerate(GUIDANCE_NAMES):
        law_episodes = outcomes[law].sum()
        row[f"{law_name}/episodes"] = int(law_episodes)
        for code, name in enumerate(OUTCOME_NAMES):
            if code:
                row[f"{law_name}/{name}"] = (float(outcomes[law, code] / law_episodes)
                                             if law_episodes else float("nan"))
    if hasattr(m, "policy_loss_sum"):  # PPO's `PPOIterationMetrics`
        row.update({name: per_update(getattr(m, f"{name}_sum").sum()) for name in PPO_LOSSES})
        return row
    row.update({
        "critic_loss": per_update(m.critic_loss_sum.sum()),
        "actor_loss": per_update(m.actor_loss_sum.sum()),
        "q_mean": per_update(m.q_sum.sum()),
        "noise_sigma": float(m.noise_sigma.mean()),
    })
    return row


def parameter_stats(agent_state: Any) -> dict[str, float]:
    """Mean and variance of every layer's kernel and bias, eval and target networks (PPO:
    actor and critic).

    The paper's figures 13-18 plot these over training.
    """
    row = {}
    if hasattr(agent_state, "params"):  # PPO's: no target networks, and the policy's std
        trees = {name: agent_state.params[name] for name in NETWORKS[:2]}
        for component, log_std in enumerate(np.asarray(agent_state.params["log_std"])):
            row[f"policy_log_std/{component}"] = float(log_std)
    else:
        trees = dict(zip(NETWORKS, (agent_state.actor_params, agent_state.critic_params,
                                    agent_state.target_actor_params,
                                    agent_state.target_critic_params), strict=True))
    for network, tree in trees.items():
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            name = "/".join(str(getattr(p, "key", p)) for p in path if
                            getattr(p, "key", None) != "params")
            values = np.asarray(leaf, np.float64)
            row[f"params/{network}/{name}/mean"] = float(values.mean())
            row[f"params/{network}/{name}/var"] = float(values.var())
    return row


class MetricsLog:
    """Append-only CSV of chunk rows; survives resume by truncating to a row count."""

    def __init__(self, path: Path):
        self.path = path
        self.columns: list[str] | None = None
        if path.exists():
            with path.open(newline="") as file:
                header = next(csv.reader(file), None)
            self.columns = header or None

    def rows(self) -> list[dict[str, str]]:
        """All rows, as strings (empty if there is no file)."""
        if not self.path.exists():
            return []
        with self.path.open(newline="") as file:
            return list(csv.DictReader(file))

    def truncate(self, num_rows: int) -> None:
        """Keep the header and the first `num_rows` rows (those a checkpoint covers).

        The file is replaced atomically (`write_text_atomically`): a process killed
        meanwhile leaves the old one. A row cut short by a kill while it was appended
        is among those dropped; with no row to keep the file is removed (its header
        may be the one cut short). An `OSError` leaves the file as it was.
        """
        if num_rows == 0:
            self.path.unlink(missing_ok=True)
            self.columns = None
            return
        rows = self.rows()
        if len(rows) < num_rows:
            raise ValueError(f"{self.path} has {len(rows)} rows but the checkpoint covers "
                             f"{num_rows}; the metrics file does not belong to this checkpoint")
        text = io.StringIO()
        self._write_rows(text, rows[:num_rows], header=True)
        write_text_atomically(self.path, text.getvalue())

    def append(self, row: Mapping[str, float]) -> None:
        """Append one row (the first row fixes the columns)."""
        header = self.columns is None
        if header:
            self.columns = list(row)
        with self.path.open("w" if header else "a", newline="") as file:
            self._write_rows(file, [row], header)
            file.flush()

    def sync(self) -> None:
        """Flush the file to the disk (fsync), so that a power loss cannot take back the
        rows a checkpoint is about to cover; nothing to do before the first row."""
        if self.columns is not None:
            fsync_file(self.path)

    def _write_rows(self, file, rows, header: bool) -> None:
        writer = csv.DictWriter(file, fieldnames=self.columns)
        if header:
            writer.writeheader()
        writer.writerows(rows)
