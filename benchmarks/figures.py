"""Figures of the benchmark results: PNGs drawn from the JSON reports, embedded in Markdown.

Run from the repository root after the benchmarks: `python -m benchmarks.figures`
(`--help` for the options). Each figure reads one report of `--results`
(env.json, train.json, scaling.json, sweep.json); a missing report skips its figures
and says so. Writes the PNGs to `--out` and a section of `--markdown` embedding them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 (after choosing the backend)

from benchmarks.env import update_markdown  # noqa: E402

MARKERS = ("<!-- benchmark-figures:start -->", "<!-- benchmark-figures:end -->")
DPI = 120

Report = dict[str, Any]


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.figures",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results"),
                        help="folder of the JSON reports (default %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/figures"),
                        help="folder of the PNGs (default %(default)s)")
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    return parser.parse_args(argv)


def _axes(title: str, xlabel: str, ylabel: str, logx: bool = True, logy: bool = True):
    """A new figure's axes, titled and labelled, log-scaled as asked."""
    figure, axes = plt.subplots(figsize=(6, 4))
    axes.set(title=title, xlabel=xlabel, ylabel=ylabel)
    if logx:
        axes.set_xscale("log", base=2)
    if logy:
        axes.set_yscale("log")
    axes.grid(True, which="both", alpha=0.3)
    return figure, axes


def _device(report: Report) -> str:
    """'cpu, 2 cores' or the accelerator's kind, for figure titles."""
    machine = report["machine"]
    if machine.get("backend") == "cpu":
        return f"cpu, {machine['cores']} cores"
    return machine.get("device_kind") or machine["backend"]


def env_vs_num_envs(report: Report, axes) -> None:
    """Agent-steps/s (best) against num_envs, one line per (impl, num_uavs) measured."""
    lines: dict[str, list[tuple[int, float]]] = {}
    for row in report["measurements"]:
        if row["status"] == "ok":
            label = row["impl"] + (f", {row['num_uavs']} UAVs" if row["num_uavs"] else "")
            lines.setdefault(label, []).append((row["num_envs"], row["agent_steps_per_s_best"]))
    for label, points in sorted(lines.items()):
        axes.plot(*zip(*sorted(points), strict=True), marker="o", label=label)
    axes.legend(fontsize=7)


def env_vs_num_uavs(report: Report, axes) -> None:
    """uavdef_jax's agent-steps/s (best) against num_uavs at one num_envs."""
    rows = report["rows"]["env"]
    axes.plot([r["num_uavs"] for r in rows], [r["agent_steps_per_s_best"] for r in rows],
              marker="o", label=f"{rows[0]['num_envs']} envs, one device")
    axes.legend(fontsize=8)


def compile_vs_num_uavs(report: Report, axes) -> None:
    """Training trace and compile seconds, and the env rollout's first call, against num_uavs."""
    compiled, env = report["rows"]["compile"], report["rows"]["env"]
    num_uavs = [r["num_uavs"] for r in compiled]
    axes.plot(num_uavs, [r["compile_s"] for r in compiled], marker="o",
              label="training: compile")
    axes.plot(num_uavs, [r["trace_s"] for r in compiled], marker="o", label="training: trace")
    axes.plot([r["num_uavs"] for r in env], [r["compile_s"] for r in env], marker="o",
              label="env rollout: first call")
    axes.set_ylim(bottom=0)
    axes.legend(fontsize=8)


def rss_vs_capacity(report: Report, axes) -> None:
    """Peak RSS, RSS before building and before + replay state, against replay capacity."""
    rows = report["rows"]["rss"]
    capacity = [r["capacity"] for r in rows]
    axes.plot(capacity, [r["peak_rss_mib"] for r in rows], marker="o", label="peak RSS")
    axes.plot(capacity, [r["rss_before_mib"] + r["replay_mib"] for r in rows], marker="o",
              linestyle="--", label="RSS before + replay state")
    axes.plot(capacity, [r["rss_before_mib"] for r in rows], marker="o", linestyle=":",
              label="RSS before (Python + JAX)")
    axes.legend(fontsize=8)


def train_vs_num_envs(report: Report, axes) -> None:
    """Training env-steps/s (best) against num_envs, fused and unfused, per device count."""
    by_devices: dict[int, list[Report]] = {}
    for row in report["rows"]:
        by_devices.setdefault(row.get("devices", 1), []).append(row)
    for devices, rows in sorted(by_devices.items()):
        num_envs = [r["num_envs"] for r in rows]
        for mode in ("fused", "unfused"):
            axes.plot(num_envs, [r[mode]["env_steps_per_s_best"] for r in rows], marker="o",
                      label=f"{mode}, {devices} device{'s' if devices > 1 else ''}")
    axes.legend(fontsize=8)


def updates_vs_num_envs(report: Report, axes) -> None:
    """Fused training's gradient updates/s (best) against num_envs, per device count."""
    by_devices: dict[int, list[Report]] = {}
    for row in report["rows"]:
        by_devices.setdefault(row.get("devices", 1), []).append(row)
    for devices, rows in sorted(by_devices.items()):
        axes.plot([r["num_envs"] for r in rows], [r["fused"]["updates_per_s_best"] for r in rows],
                  marker="o", label=f"fused, {devices} device{'s' if devices > 1 else ''}")
    axes.legend(fontsize=8)


def sweep_vs_size(report: Report, axes) -> None:
    """Seconds of S members in one program and one by one, with and without compiling."""
    rows = report["sizes"]
    members = [r["members"] for r in rows]
    axes.set_xticks(members)
    for way, label in (("one_program", "one program"), ("one_by_one", "one by one")):
        axes.plot(members, [r[way]["with_compile_s"] for r in rows], marker="o",
                  label=f"{label}, with compiling")
        axes.plot(members, [r[way]["run_s"] for r in rows], marker="o", linestyle="--",
                  label=f"{label}, without")
    axes.set_ylim(bottom=0)
    axes.legend(fontsize=8)


# (file stem, report, title, x label, y label, log x, log y, draw)
FIGURES: list[tuple[str, str, str, str, str, bool, bool, Callable]] = [
    ("env_vs_num_envs", "env.json", "Env throughput", "num_envs", "agent-steps/s",
     True, True, env_vs_num_envs),
    ("env_vs_num_uavs", "scaling.json", "Env throughput", "num_uavs", "agent-steps/s",
     True, True, env_vs_num_uavs),
    ("train_vs_num_envs", "train.json", "Training throughput", "num_envs", "env-steps/s",
     True, True, train_vs_num_envs),
    ("updates_vs_num_envs", "train.json", "Training updates", "num_envs", "updates/s",
     True, True, updates_vs_num_envs),
    ("compile_vs_num_uavs", "scaling.json", "Compile time", "num_uavs", "seconds",
     True, False, compile_vs_num_uavs),
    ("rss_vs_capacity", "scaling.json", "Peak memory", "replay capacity (transitions)",
     "MiB", True, True, rss_vs_capacity),
    ("sweep_vs_size", "sweep.json", "Sweep: S members", "members S", "seconds",
     False, False, sweep_vs_size),
]


def draw_all(results: Path, out: Path) -> tuple[list[Path], list[str]]:
    """Every figure whose report exists, as PNGs in `out`; and a note per missing report."""
    out.mkdir(parents=True, exist_ok=True)
    written, missing = [], set()
    for stem, name, title, xlabel, ylabel, logx, logy, draw in FIGURES:
        path = results / name
        if not path.exists():
            missing.add(name)
            continue
        report = json.loads(path.read_text())
        figure, axes = _axes(f"{title} ({_device(report)})", xlabel, ylabel, logx, logy)
        draw(report, axes)
        figure.tight_layout()
        figure.savefig(out / f"{stem}.png", dpi=DPI)
        plt.close(figure)
        written.append(out / f"{stem}.png")
    return written, [f"{name} not found in {results}: its figures are missing"
                     for name in sorted(missing)]


def markdown_section(figures: list[Path], notes: list[str], markdown: Path) -> str:
    """The figures section, markers included, with image paths relative to `markdown`."""
    lines = [MARKERS[0], "## Figures", "",
             "Drawn by `python -m benchmarks.figures` from the JSON reports of the sections "
             "above.", ""]
    for path in figures:
        relative = Path(os.path.relpath(path.resolve(), markdown.resolve().parent)).as_posix()
        lines += [f"![{path.stem.replace('_', ' ')}]({relative})", ""]
    lines += [f"- {note}" for note in notes]
    return "\n".join([*lines, MARKERS[1]]) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    figures, notes = draw_all(args.results, args.out)
    update_markdown(args.markdown, markdown_section(figures, notes, args.markdown), MARKERS)
    print(f"wrote {len(figures)} figures to {args.out} and {args.markdown}")
    for note in notes:
        print(note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
