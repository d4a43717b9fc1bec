"""`notebooks/quickstart.ipynb` runs top to bottom (tiny budget, outputs in a temp dir)."""

from __future__ import annotations

from pathlib import Path

import jax
import nbformat
import pytest
from nbclient import NotebookClient
from tiny_runs import CHUNKS, ITERATIONS_PER_CHUNK, canonical_overrides, shared_run

from uavdef_jax.evaluation.export import export_policy

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "quickstart.ipynb"
# The notebook's small run is the tests' canonical computation (compiled once per pytest
# run); the notebook splits its overrides on spaces.
CONFIG = ROOT / "configs" / "paper.yaml"
TINY = canonical_overrides()
ENV_STEPS = 8 * CHUNKS * ITERATIONS_PER_CHUNK
EPISODES = 16  # test_evaluate.py's: the same compiled rollouts
# The notebook's PPO run: configs/ppo.yaml at a tiny size, 4 iterations in 2 chunks.
TINY_PPO = ["agent.actor_hidden=[16]", "agent.critic_hidden=[16]", "agent.ppo_epochs=2",
            "agent.ppo_minibatches=2", "train.num_envs=8", "train.steps_per_iteration=4",
            "train.num_chunks=2", "train.checkpoint_every_chunks=2",
            f"train.greedy_eval_episodes={EPISODES}"]


def repo_state() -> tuple:
    """What the notebook would change if it wrote into the repository."""
    return (sorted(NOTEBOOK.parent.iterdir()), NOTEBOOK.read_bytes(),
            [path.exists() for path in (ROOT / "runs" / "notebook", ROOT / "pretrained")])


def test_the_notebook_is_committed_without_outputs():
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(notebook)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)


@pytest.mark.slow
def test_the_notebook_runs_top_to_bottom(tmp_path, monkeypatch):
    """The kernel inherits the suite's compile flags and compilation cache (conftest.py)
    and sees the suite's two CPU devices, so that the notebook's small run (the canonical
    computation) can load the suite's compiled programs instead of compiling its own."""
    pretrained = export_policy(shared_run("single"), tmp_path / "default-5uav")
    out = tmp_path / "notebook"
    assert not any(" " in override for override in TINY)
    for name, value in [("UAVDEF_NOTEBOOK_CONFIG", CONFIG),
                        ("UAVDEF_NOTEBOOK_ENV_STEPS", ENV_STEPS),
                        ("UAVDEF_NOTEBOOK_EPISODES", EPISODES),
                        ("UAVDEF_NOTEBOOK_SET", " ".join(TINY)),
                        ("UAVDEF_NOTEBOOK_PPO_ENV_STEPS", 8 * 4 * 4),
                        ("UAVDEF_NOTEBOOK_PPO_SET", " ".join(TINY_PPO)),
                        ("UAVDEF_PRETRAINED", pretrained), ("UAVDEF_NOTEBOOK_OUT", out),
                        ("JAX_NUM_CPU_DEVICES", len(jax.devices()))]:
        monkeypatch.setenv(name, str(value))
    untouched = repo_state()
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(notebook, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()  # raises CellExecutionError with the failing cell's traceback

    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert f"repository {ROOT}" in text
    for expected in ("policy intercept", "small run, 5 UAVs", "pretrained, 5 UAVs",
                     "pretrained, 30 UAVs", f"of {EPISODES} |",
                     "PPO (own critic) trained 128 env steps"):
        assert expected in text, expected
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) == 5  # curves of the three runs, trajectories at 5 and 30 UAVs
    assert sorted(p.name for p in (out / "figures").iterdir()) == [
        "curves_pretrained.png", "curves_small-ppo-run.png", "curves_small-run.png",
        "trajectory_30uav.png", "trajectory_5uav.png"]
    assert (out / "small-run" / "metrics.csv").is_file()
    assert "approx_kl" in (out / "small-ppo-run" / "metrics.csv").read_text().splitlines()[0]
    assert (out / "small-5uav" / "policy").is_dir()
    # Nothing was written into the repository.
    assert repo_state() == untouched
