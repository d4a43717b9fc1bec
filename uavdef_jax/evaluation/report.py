"""Helpers shared by the evaluation command lines (`rollout`, `evaluate`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from uavdef_jax.files import write_json_atomically


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def format_summary(policy: str, summary: dict) -> str:
    """Human-readable lines of a `summarize_outcomes` dict: overall and per guidance law."""
    def line(label: str, s: dict) -> str:
        if not s["episodes"]:
            return f"{label:<18} no episodes"
        low, high = s["success_ci95"]
        breakdown = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items())
        return (f"{label:<18} success {s['success_rate']:6.1%} "
                f"[95% CI {low:.1%}, {high:.1%}] of {s['episodes']} | {breakdown} | "
                f"mean length {s['mean_episode_length']:.1f}")

    lines = [f"policy {policy}", line("all", summary)]
    lines += [line(name, s) for name, s in summary["per_guidance"].items()]
    return "\n".join(lines)


def write_json(path: str | Path, data: Any) -> Path:
    """Replace `path` with `data` as indented JSON in one step (`write_json_atomically`),
    creating the parent directories."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomically(path, data)
    return path
