"""Property tests: load_policy with any name, any folder (agent, run and schedule files of any content), any
``which`` and ``name``: a policy, or a one-line LmagError naming what was given."""

import json

from hypothesis import given, settings
from hypothesis import strategies as st
from properties import anything, check_refusal, json_anything

from lmag_core.env.baselines import BASELINES
from lmag_core.env.policy import MANUAL, Policy
from lmag_core.errors import LmagError
from lmag_core.policies.catalog import load_policy
from lmag_core.policies.schedule import SCHEDULE_FILE, shipped_schedules
from lmag_core.training import runs

# names: the ones load_policy knows (baselines, manual, schedules) changed a little, and anything else
known = st.sampled_from([*BASELINES, MANUAL, *shipped_schedules()])
names = st.one_of(known, known.map(lambda n: n.upper()), known.map(lambda n: n + "x"), known.map(lambda n: n[:-1]),
                  st.text(max_size=20), st.text(alphabet="abc/-.RF1", max_size=20), anything)
which = st.one_of(st.sampled_from(list(runs.POINTERS)), anything)
label = st.one_of(st.none(), st.text(max_size=8), anything)


def check(call, *values):
    try:
        policy = call()
    except LmagError as err:
        check_refusal(err, *values)
        return None
    assert isinstance(policy, Policy) and isinstance(policy.name, str)
    policy.reset()
    return policy


@settings(max_examples=120)
@given(spec=names, which=which, name=label)
def test_load_policy_by_any_name(spec, which, name):
    policy = check(lambda: load_policy(spec, which, name), spec, which, name)
    if policy is not None and isinstance(spec, str) and spec in BASELINES:
        assert policy.name == (name or spec)  # the baseline asked for, not another


# folders holding the files load_policy looks for, with any content
files = st.sampled_from([runs.AGENT_FILE, runs.CONFIG_FILE, SCHEDULE_FILE, "latest.json", "best.json", "x.json"])
contents = st.one_of(json_anything.map(lambda v: json.dumps(v, allow_nan=True)), st.text(max_size=30),
                     st.fixed_dictionaries({"format_version": st.integers(0, 3), "agent": st.sampled_from(["mlp", "lm", "x"])},
                                           optional={"weights": st.sampled_from(["full", "compact", "x"])}).map(json.dumps))


@settings(max_examples=40)
@given(layout=st.dictionaries(files, contents, max_size=3), as_file=st.booleans(), which=which)
def test_load_policy_from_any_folder(tmp_path_factory, layout, as_file, which):
    folder = tmp_path_factory.mktemp("policy")
    for file, text in layout.items():
        (folder / file).write_text(text)
    spec = folder / next(iter(layout)) if as_file and layout else folder
    check(lambda: load_policy(spec, which), str(spec), which, str(folder))
