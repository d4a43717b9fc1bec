"""Population-based training: the exploit step on device, the lineage, exact resume."""

from __future__ import annotations

import csv
import json
import shutil
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from flax import struct
from test_sweep import BASE, TIMING_COLUMNS

import train
from uavdef_jax.config import LearningBudgetWarning, load_config
from uavdef_jax.evaluation.policies import load_run_policy
from uavdef_jax.experiments import pbt as pbt_experiment
from uavdef_jax.experiments.pbt import (
    MAX_POPULATION,
    PBTError,
    load_pbt,
    member_seed,
    train_pbt,
)
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.pbt import (
    ExploitPlan,
    FieldRange,
    exploit_and_explore,
    explore,
    select_parents,
)
from uavdef_jax.training.runner import member_sharding, run_training
from uavdef_jax.training.traced import Hyperparameters

pytestmark = pytest.mark.filterwarnings("ignore::uavdef_jax.config.LearningBudgetWarning")

LR = FieldRange("agent.actor_lr", "log_uniform", low=1e-4, high=1e-3)
GAMMA = FieldRange("agent.gamma", "uniform", low=0.9, high=0.99)
PERIOD = FieldRange("agent.target_update_period", "choice", choices=(1, 5, 10), integer=True)


def _plan(size=4, replaced=1, resample=0.25, copy_replay=True, fields=(LR, GAMMA, PERIOD)):
    return ExploitPlan(population_size=size, replaced=replaced, fields=tuple(fields),
                       resample_probability=resample, perturb_factors=(0.8, 1.25),
                       copy_replay=copy_replay)


@struct.dataclass
class _State:
    """A hand-built population state: what PBT copies (agent, replay) and what it must not."""

    agent: dict
    replay: dict
    env_state: jax.Array
    key: jax.Array


def _population_state(members: int) -> _State:
    ids = jnp.arange(members, dtype=jnp.float32)
    return _State(agent={"actor": ids[:, None] * jnp.ones((members, 3)),
                         "count": jnp.arange(members, dtype=jnp.int32) * 10},
                  replay={"data": 100.0 + ids[:, None, None] * jnp.ones((members, 2, 2))},
                  env_state=-ids, key=jax.random.split(jax.random.key(0), members))


def _values(members: int) -> Hyperparameters:
    return Hyperparameters({
        "agent.actor_lr": np.linspace(2e-4, 8e-4, members).astype(np.float32),
        "agent.gamma": np.linspace(0.91, 0.98, members).astype(np.float32),
        "agent.target_update_period": np.full(members, 5, np.int32)})


def test_select_parents_replaces_the_bottom_with_members_of_the_top():
    scores = jnp.array([0.5, 0.9, 0.1, 0.7, 0.3, 0.9])  # ranked 1, 5, 3, 0, 4, 2 (ties: index)
    for seed in range(20):
        parents = np.asarray(select_parents(jax.random.key(seed), scores, 2))
        assert list(parents[[0, 1, 3, 5]]) == [0, 1, 3, 5]  # the top 4 keep their own
        assert set(parents[[2, 4]]) <= {1, 5}  # the bottom 2 copy from the top 2
    draws = {tuple(np.asarray(select_parents(jax.random.key(s), scores, 2))) for s in range(20)}
    assert len(draws) > 1  # the parent is drawn, not always the best
    assert list(np.asarray(select_parents(jax.random.key(0), scores, 0))) == list(range(6))


@pytest.mark.parametrize("copy_replay", [True, False])
def test_an_exploit_step_copies_exactly_the_chosen_members(copy_replay):
    """Two populations of 4 stacked population-major; the worst member of each (scores
    known) takes a top member's agent (and replay with copy_replay); every other leaf
    and member is untouched."""
    members, plan = 8, _plan(size=4, replaced=1, copy_replay=copy_replay)
    state, values = _population_state(members), _values(members)
    before = jax.device_get(state)
    scores = np.array([0.2, 0.9, 0.5, 0.4, 0.6, 0.3, 0.1, 0.8])  # worst: 0 and 6 (2 of pop 1)
    new_state, new_values, result = exploit_and_explore(state, values, scores,
                                                        np.array([3, 4]), chunk=2, plan=plan)
    parents, replaced = np.asarray(result.parents), np.asarray(result.replaced)
    assert list(replaced) == [True, False, False, False, False, False, True, False]
    assert parents[0] == 1 and parents[6] == 3  # the best of each population (index within)
    sources = np.array([1, 1, 2, 3, 4, 5, 7, 7])
    np.testing.assert_array_equal(new_state.agent["actor"], before.agent["actor"][sources])
    np.testing.assert_array_equal(new_state.agent["count"], before.agent["count"][sources])
    own_replay = before.replay["data"][sources if copy_replay else np.arange(members)]
    np.testing.assert_array_equal(new_state.replay["data"], own_replay)
    np.testing.assert_array_equal(new_state.env_state, before.env_state)
    np.testing.assert_array_equal(jax.random.key_data(new_state.key),
                                  jax.random.key_data(before.key))
    for name, column in values.values.items():
        kept = ~replaced
        np.testing.assert_array_equal(np.asarray(new_values.values[name])[kept], column[kept])


def test_an_exploit_step_over_members_spread_on_two_devices_keeps_their_layout():
    """The members of a population spread over the session's two CPU devices: the same
    step as on one device, each leaf still spread over both."""
    members, plan = 8, _plan(size=4, replaced=1)
    scores = np.array([0.2, 0.9, 0.5, 0.4, 0.6, 0.3, 0.1, 0.8])
    expected = exploit_and_explore(_population_state(members), _values(members), scores,
                                   np.array([3, 4]), chunk=2, plan=plan)
    spread = jax.device_put(_population_state(members), member_sharding(2))
    got = exploit_and_explore(spread, _values(members), scores, np.array([3, 4]), chunk=2,
                              plan=plan)
    for a, b in zip(jax.tree.leaves(jax.tree.map(_words, expected)),
                    jax.tree.leaves(jax.tree.map(_words, got)), strict=True):
        np.testing.assert_array_equal(a, b)
    for leaf in jax.tree.leaves(got[0]):
        assert leaf.sharding == member_sharding(2)


def _words(leaf):
    return jax.random.key_data(leaf) if jax.dtypes.issubdtype(leaf.dtype,
                                                                jax.dtypes.prng_key) else leaf


def test_explore_stays_in_bounds_and_is_reproducible_from_the_key():
    size = 64
    values = _values(size)
    parents = jnp.asarray(np.where(np.arange(size) % 2 == 0, 1, np.arange(size)), jnp.int32)
    moved = np.arange(size) % 2 == 0
    moved[1] = False
    for resample in (0.0, 0.5, 1.0):
        plan = _plan(size=size, replaced=size // 2, resample=resample)
        first = explore(jax.random.key(7), values, parents, plan)
        again = explore(jax.random.key(7), values, parents, plan)
        other = explore(jax.random.key(8), values, parents, plan)
        for field in plan.fields:
            new = np.asarray(first.values[field.name])
            np.testing.assert_array_equal(new, np.asarray(again.values[field.name]))
            np.testing.assert_array_equal(new[~moved], values.values[field.name][~moved])
            if field.integer:
                assert new.dtype == np.int32 and set(new[moved]) <= set(field.choices)
            else:
                assert new.dtype == np.float32
                assert (new[moved] >= np.float32(field.low)).all()
                assert (new[moved] <= np.float32(field.high)).all()
        lr = np.asarray(first.values["agent.actor_lr"])[moved]
        parent_lr = values.values["agent.actor_lr"][1]
        perturbed = np.isin(lr, np.clip(parent_lr * np.float32([0.8, 1.25]), 1e-4, 1e-3))
        assert perturbed.all() if resample == 0.0 else not perturbed.all()
        assert not np.array_equal(lr, np.asarray(other.values["agent.actor_lr"])[moved])


def _write_pbt(tmp_path: Path, name: str = "tiny", **spec) -> Path:
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(BASE))
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({
        "base": "base.yaml", "set": ["train.checkpoint_every_chunks=1"], "population": 4,
        "truncation": 0.5, "eval_episodes": 16,
        "space": {"agent.actor_lr": {"log_uniform": [1.0e-4, 1.0e-3]}}, **spec}))
    return path


@pytest.fixture(scope="module")
def finished_pbt(tmp_path_factory):
    """A population of 4 (BASE: 2 chunks, traced actor_lr, the program of test_sweep's
    groups), an exploit step after chunk 1 and a checkpoint every chunk, trained by
    `train.py --pbt`: (PBT file, PBT dir)."""
    tmp_path = tmp_path_factory.mktemp("pbt")
    path = _write_pbt(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LearningBudgetWarning)
        assert train.main(["--pbt", str(path), "--run-dir", str(tmp_path / "pbt"),
                           "--no-progress"]) == 0
    return path, tmp_path / "pbt"


def _lineage(out: Path) -> list[dict[str, str]]:
    with open(out / "pbt.csv") as handle:
        return list(csv.DictReader(handle))


def test_lineage_rows_agree_with_the_members_checkpoints(finished_pbt):
    path, out = finished_pbt
    spec = load_pbt(path)
    rows = _lineage(out)
    assert [int(r["chunk"]) for r in rows] == [0] * 4 + [1] * 4
    start, exploit = rows[:4], rows[4:]
    for index, row in enumerate(start):
        assert float(row["agent.actor_lr"]) == spec.initial[0][index].agent.actor_lr
    assert sum(int(r["replaced"]) for r in exploit) == 2  # floor(0.5 x 4)
    run_dir = {int(r["member"]): out / "population_0" / f"seed_{r['member_seed']}"
               for r in exploit}
    scores = [float(r["score"]) for r in exploit]
    for row in exploit:
        member, parent = int(row["member"]), int(row["parent"])
        meta = ckpt.read_meta(ckpt.checkpoint_path(run_dir[member], 1))
        assert meta["config"]["agent"]["actor_lr"] == float(row["agent.actor_lr"])
        greedy = _learning(run_dir[member])[0]["greedy_success_rate"]
        assert float(row["score"]) == float(greedy)  # the member's greedy success of chunk 1
        if int(row["replaced"]):
            ranks = np.argsort(-np.asarray(scores), stable=True)
            assert list(ranks).index(member) >= 2 > list(ranks).index(parent)
            ours, theirs = (load_run_policy(run_dir[m], ckpt.checkpoint_path(run_dir[m], 1))
                            for m in (member, parent))
            for a, b in zip(jax.tree.leaves(ours.actor_params),
                            jax.tree.leaves(theirs.actor_params), strict=True):
                np.testing.assert_array_equal(a, b)
        else:
            assert parent == member
            assert float(row["agent.actor_lr"]) == float(start[member]["agent.actor_lr"])
    saved = yaml.safe_load((run_dir[0] / "config.yaml").read_text())
    assert saved["agent"]["actor_lr"] == float(exploit[0]["agent.actor_lr"])
    summary = json.loads((out / "summary.json").read_text())
    best = summary["populations"][0]
    assert best["best_selection_success"] == max(
        m["selection_success"] for m in summary["members"])
    assert (out / "pbt.png").stat().st_size > 0


def _learning(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv") as handle:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS}
                for row in csv.DictReader(handle)]


@pytest.mark.parametrize("killed", ["after checkpoint 1", "after the exploit step, before "
                                    "checkpoint 1"])
def test_a_pbt_run_killed_and_resumed_equals_the_uninterrupted_one(finished_pbt, tmp_path,
                                                                    killed):
    """A kill during chunk 2 (checkpoint 2 unwritten), or between the exploit step of
    chunk 1 and its checkpoint (config.yaml and pbt.csv already hold the exploit's
    values, no checkpoint does): `--resume` ends with the uninterrupted run's lineage,
    metrics and summary."""
    path, whole = finished_pbt
    out = shutil.copytree(whole, tmp_path / "pbt")
    for name in ("summary.json", "summary.csv", "pbt.png"):
        (out / name).unlink()
    members = sorted(p for p in (out / "population_0").iterdir() if p.is_dir())
    for member in members:
        shutil.rmtree(member / "checkpoints" / "2")
        if killed != "after checkpoint 1":
            shutil.rmtree(member / "checkpoints" / "1")
            shutil.rmtree(member / "best_policy")
            text = (member / "metrics.csv").read_text().splitlines(keepends=True)
            (member / "metrics.csv").write_text("".join(text[:2]))  # the header and chunk 1
    assert train.main(["--pbt", str(path), "--run-dir", str(out), "--no-progress",
                       "--resume"]) == 0
    assert (out / "pbt.csv").read_text() == (whole / "pbt.csv").read_text()
    assert (out / "summary.csv").read_text() == (whole / "summary.csv").read_text()
    for member in members:
        relative = member.relative_to(out)
        assert _learning(member) == _learning(whole / relative), relative
        assert (member / "config.yaml").read_text() == (whole / relative / "config.yaml"
                                                        ).read_text()


def test_one_member_without_exploit_steps_equals_a_plain_run(tmp_path):
    path = _write_pbt(tmp_path, population=1, exploit_every_chunks=0,
                      space={"agent.actor_lr": {"choice": [1.0e-4]}})
    assert train.main(["--pbt", str(path), "--run-dir", str(tmp_path / "pbt"),
                       "--no-progress"]) == 0
    config = load_config(tmp_path / "base.yaml", ["agent.actor_lr=1.0e-4"])
    run_training(config, tmp_path / "plain", progress=False)
    member = tmp_path / "pbt" / "population_0" / "seed_0"
    rows, plain = _learning(member), _learning(tmp_path / "plain")
    assert len(rows) == len(plain) == 2
    for a, b in zip(rows, plain, strict=True):
        for name in b:
            np.testing.assert_allclose(float(a[name]), float(b[name]), rtol=1e-4, atol=1e-6,
                                       err_msg=name)
    assert len(_lineage(tmp_path / "pbt")) == 1  # the start; no exploit step


def test_a_population_too_large_for_memory_is_refused_before_anything_is_written(
        tmp_path, monkeypatch, capsys):
    path = _write_pbt(tmp_path)
    monkeypatch.setattr(pbt_experiment, "available_memory", lambda devices: (1000, "this test"))
    assert train.main(["--pbt", str(path), "--run-dir", str(tmp_path / "pbt"),
                       "--no-progress"]) == 2
    error = capsys.readouterr().err
    assert "cannot fit in memory" in error and "lower population" in error
    assert "replay.capacity" in error and "this test has 1.0 kB" in error
    assert not (tmp_path / "pbt" / "pbt.json").exists()


@pytest.mark.parametrize(("spec", "message"), [
    ({"population": 0}, "population=0 is invalid"),
    ({"population": MAX_POPULATION + 1}, "population=1025 is invalid"),
    ({"truncation": 0.6}, "must be <= 0.5"),
    ({"truncation": 0.1}, "replaces no member"),
    ({"resample_probability": 1.5}, "resample_probability=1.5 is invalid"),
    ({"perturb_factors": [0.8, -1]}, "perturb_factors=[0.8, -1] is invalid"),
    ({"copy_replay": "yes"}, "copy_replay='yes' is invalid"),
    ({"exploit_every_chunks": 2}, "must be < 2"),
    ({"exploit_every_chunks": -1}, "exploit_every_chunks=-1 is invalid"),
    ({"seeds": [2**22]}, "a PBT seed must be < 4194304"),
    ({"space": {}}, "space={} is invalid"),
    ({"space": {"agent.n_step": {"choice": [1, 3]}}}, "PBT moves traced fields only"),
    ({"space": {"agent.log_std_init": {"uniform": [-1, 0]}}}, "cannot move it"),
    ({"space": {"agent.target_update_period": {"uniform": [1, 10]}}}, "integer field"),
    ({"space": {"agent.actor_lr": {"log_uniform": [0, 1]}}}, "the bounds must be > 0"),
    ({"space": {"agent.gamma": {"uniform": [0.5, 1.5]}}}, "is not a valid config"),
    ({"space": {"agent.noise_sigma_min": {"uniform": [0.1, 0.9]},
                "agent.noise_sigma_max": {"uniform": [0.2, 0.8]}}}, "is not a valid config"),
    ({"grid": {}}, "unknown key(s) ['grid']"),
])
def test_bad_pbt_files_are_refused_naming_the_key(tmp_path, spec, message):
    with pytest.raises(PBTError) as error:
        load_pbt(_write_pbt(tmp_path, **spec))
    assert message in str(error.value)


def test_cli_refuses_pbt_with_a_config_a_seed_or_a_sweep(tmp_path, capsys):
    path = str(_write_pbt(tmp_path))
    for extra, message in ((["--seed", "1"], "drop --config and --seed"),
                           (["--sweep", path], "not both"),
                           (["--devices", "3"], "cannot spread 1 population(s) x 4 members"),
                           (["--devices", "2", "--set", "train.num_devices=2"],
                            "drop train.num_devices")):
        assert train.main(["--pbt", path, *extra]) == 2
        assert message in capsys.readouterr().err


def test_initial_values_are_a_random_sweep_s_and_member_seeds_do_not_collide(tmp_path):
    from uavdef_jax.experiments.sweep import load_sweep

    spec = load_pbt(_write_pbt(tmp_path, seeds=[0, 5]))
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump({
        "base": "base.yaml", "seeds": [5], "random": {"samples": 4, "seed": 5, "space": {
            "agent.actor_lr": {"log_uniform": [1.0e-4, 1.0e-3]}}}}))
    sweep = load_sweep(tmp_path / "sweep.yaml")
    assert [c.agent.actor_lr for c in spec.initial[1]] == [
        v.config.agent.actor_lr for v in sweep.variants]
    seeds = [c.train.seed for population in spec.initial for c in population]
    assert seeds == [0, 1, 2, 3, 5 * MAX_POPULATION, *(member_seed(5, i) for i in (1, 2, 3))]
    assert len({member.run_dir for member in spec.members(tmp_path)}) == 8
    with pytest.raises(RuntimeError, match="holds no PBT run"):
        train_pbt(spec, tmp_path / "missing", resume=True, progress=False)


@pytest.mark.parametrize("path", sorted(Path(__file__).resolve().parents[1].glob(
    "configs/pbt/*.yaml")))
def test_the_shipped_pbt_files_load(path):
    spec = load_pbt(path)
    assert spec.population >= 2
    assert spec.plan.replaced >= 1 if spec.exploit_every_chunks else spec.plan.replaced == 0


@pytest.mark.parametrize("name", ["hard", "lone"])
def test_the_shipped_random_search_starts_where_pbt_does(name):
    pbt_dir = Path(__file__).resolve().parents[1] / "configs" / "pbt"
    pbt, search = load_pbt(pbt_dir / f"{name}.yaml"), load_pbt(pbt_dir / f"{name}-random.yaml")
    assert [c.agent for c in pbt.initial[0]] == [c.agent for c in search.initial[0]]
    assert [(c.env, c.train) for c in pbt.initial[0]] == [
        (c.env, c.train) for c in search.initial[0]]
    assert search.plan.fields == pbt.plan.fields
