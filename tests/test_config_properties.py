"""Property: any YAML tree loads into a valid `Config` or raises the loader's `ConfigError`.

Hypothesis builds trees of the config's sections and keys (and unknown ones) holding
values of every type YAML has: huge integers, floats with inf, NaN and 1e39, strings
that YAML 1.1 reads as numbers or booleans, nested lists and mappings, None. Nothing
is compiled: a load is YAML and Python checks only.
"""

from __future__ import annotations

import dataclasses
import warnings

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from uavdef_jax.config import (
    SECTIONS,
    Config,
    ConfigError,
    LearningBudgetWarning,
    load_config,
    save_config,
)
from uavdef_jax.env.params import FIELD_KINDS


class _Digits:
    """An integer of `count` digits, too long for Python's int() (over 4300 digits)."""

    def __init__(self, count: int):
        self.count = count


class _Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper that writes `_Digits` as a plain integer scalar."""


_Dumper.add_representer(
    _Digits, lambda dumper, value: dumper.represent_scalar("tag:yaml.org,2002:int",
                                                           "9" * value.count))

CHOICES = ["tanh", "clip", "linear", "raw", "body_frame", "rmsprop", "adam", "sgd",
           "prioritised", "uniform", "paper", "egocentric", "team", "shooter"]
# Values that some fields take (a third of the keys then load), and values of any type.
PLAUSIBLE = st.one_of(st.integers(0, 300), st.floats(0, 1), st.booleans(),
                      st.sampled_from(CHOICES), st.lists(st.integers(1, 64), min_size=1,
                                                         max_size=3))
WILD = st.one_of(
    st.none(), st.integers(-2**70, 2**70),
    st.sampled_from([2**20, 2**30 + 1, 2**31, 2**32, 2**63, 10**40]),
    st.floats(), st.sampled_from([1e-50, 1e39, -1e39, 3.4e38]),
    st.text(max_size=8), st.sampled_from(["5e-2", "1.0e5", "1e39", "yes", "off", "~", ".nan"]),
    st.builds(_Digits, st.integers(4301, 5000)),
)
VALUES = st.recursive(
    st.one_of(PLAUSIBLE, PLAUSIBLE, WILD), lambda children: st.one_of(
        st.lists(children, max_size=4),
        st.dictionaries(st.one_of(st.text(max_size=6), st.integers()), children, max_size=3)),
    max_leaves=4)
FIELDS = {name: [f.name for f in dataclasses.fields(cls)] for name, cls in SECTIONS.items()}
PARAM_FIELDS = [*FIELD_KINDS, "no_such_field"]


# 1 in 10 and 1 in 20 (not a bound of the integers: those come often)
SOMETIMES = st.integers(0, 9).map(lambda i: i == 7)
RARELY = st.integers(0, 19).map(lambda i: i == 7)


@st.composite
def config_trees(draw) -> object:
    """A YAML tree: mostly a mapping of sections, each of a few known or unknown keys."""
    tree = {}
    for name in draw(st.lists(st.sampled_from(list(SECTIONS)), unique=True, max_size=4)):
        keys = st.sampled_from([*FIELDS[name], *FIELDS[name], "no_such_key", 3, None])
        section = draw(VALUES if draw(SOMETIMES) else st.dictionaries(keys, VALUES, max_size=2))
        if name == "env" and isinstance(section, dict) and draw(st.booleans()):
            section["params"] = draw(st.dictionaries(st.sampled_from(PARAM_FIELDS), VALUES,
                                                     max_size=2))
        tree[name] = section
    if draw(RARELY):
        tree.update(dict.fromkeys(draw(st.lists(st.sampled_from(["agents", 3, None]),
                                                min_size=1, max_size=3)), {}))
    return draw(VALUES) if draw(RARELY) else tree


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("trees")


@settings(max_examples=100)  # about a third load; 2-3 s
@given(tree=config_trees())
def test_any_yaml_tree_loads_as_a_valid_config_or_raises_config_error(tree, folder):
    path = folder / "config.yaml"
    path.write_text(yaml.dump(tree, Dumper=_Dumper))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LearningBudgetWarning)
        try:
            config = load_config(path)
        except ConfigError as error:
            assert len(str(error)) < 1500  # values are cut short; known-key lists are not
            return
        assert isinstance(config, Config)
        save_config(config, folder / "saved.yaml")
        assert load_config(folder / "saved.yaml") == config
