"""A policy is a law (issue 31 item 3): any Python callable observation -> action, declared with
``wmr_ftc.user_laws.policy``, named in a scenario and run by the sampled loop; the continuous
engines refuse it."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import wmr_ftc
from wmr_ftc.controllers import Controller
from wmr_ftc.errors import ConfigError, UnsupportedByEngine
from wmr_ftc.scenario import SampledData
from wmr_ftc.scenario_format import scenario_from_toml, scenario_to_toml

sys.path.insert(0, str(Path(__file__).resolve().parent))  # user_law_examples

SAMPLED = SampledData(rate_hz=100.0, noise_x=1e-3, noise_y=1e-3, noise_theta=1e-3, encoder_cpr=4096, seed=3)


def scenario(law="mixed_gain", horizon=3.0, sampled=SAMPLED, **controller):
    return dataclasses.replace(wmr_ftc.paper_scenario(horizon=horizon), sampled=sampled,
                               controller=Controller(law=law, **controller))


def test_the_paper_law_as_a_policy_gives_the_sampled_engines_run_bit_for_bit():
    """The policy runs RealTimeController (the built-in law (23)) on its observation, i.e. on the
    measurement the sampled engine's own controller gets (the same noise rows, the same encoder
    counts): the two runs must be the same floats, sample for sample. Exact: the same compiled
    functions on the same inputs."""
    builtin = wmr_ftc.simulate(scenario())
    policy = wmr_ftc.simulate(scenario("user_law_examples:paper_law_policy"))
    assert builtin.status == policy.status == "success", policy.message
    np.testing.assert_array_equal(builtin.t, policy.t)
    np.testing.assert_array_equal(builtin.states, policy.states)
    np.testing.assert_array_equal(builtin["u1"], policy["u1"])
    np.testing.assert_array_equal(builtin["tau2"], policy["tau2"])
    assert policy.whole_controller and policy.provenance["controller_events"]["steps"] == 300


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_the_continuous_engines_refuse_a_policy_saying_why(engine):
    with pytest.raises(UnsupportedByEngine, match=r"`controller.law`: user_law_examples:zero_policy is a policy, a "
                                                  r"sampled-data controller: only the sampled loop runs it"):
        wmr_ftc.simulate(scenario("user_law_examples:zero_policy", sampled=None), engine=engine)


def test_a_policy_is_judged_on_the_performance_spec():
    r = wmr_ftc.simulate(scenario("user_law_examples:zero_policy"))
    assert r.status == "envelope_violation" and r.violated_constraint == "0 < e < k (6)"
    assert np.all(r["u1"] == 0.0)


def test_a_policy_action_that_is_not_two_finite_numbers_ends_the_run_naming_it():
    r = wmr_ftc.simulate(scenario("user_law_examples:nan_after_100ms"))
    assert r.status == "integration_failure"
    assert r.message.startswith("the policy user_law_examples:nan_after_100ms returned (nan, 0.0) at t = 0.1 s")
    assert r.t[-1] == pytest.approx(0.1)


def test_a_policy_that_raises_ends_the_run_naming_the_exception():
    r = wmr_ftc.simulate(scenario("user_law_examples:raises_after_100ms"))
    assert r.status == "integration_failure"
    assert "returned 'an exception (RuntimeError: no model for this state)' at t = 0.1 s" in r.message


def test_a_policy_factory_builds_its_policy_from_a_file(tmp_path):
    path = tmp_path / "policy.json"
    path.write_text(json.dumps({"gain": 2.0}))
    scn = scenario("user_law_examples:gain_policy", horizon=0.05, policy_file=str(path))
    r = wmr_ftc.simulate(scn)
    x_d, y_d = r["x_d"][0], r["y_d"][0]
    # the first command, u = gain (reference - measured position), measured with the seed's noise
    assert r["u1"][0] == pytest.approx(2.0 * (x_d - r["x"][0]), abs=2.0 * 5e-3)
    assert r["u2"][0] == pytest.approx(2.0 * (y_d - r["y"][0]), abs=2.0 * 5e-3)
    assert scenario_from_toml(scenario_to_toml(scn)) == scn


@pytest.mark.parametrize("controller, match", [
    ({"law": "user_law_examples:gain_policy"}, r"`controller.policy_file`: expected the file "
                                               r"user_law_examples:gain_policy builds its policy from"),
    ({"law": "user_law_examples:gain_policy", "policy_file": "no/such/file.json"},
     r"`controller.policy_file`: expected an existing file, got 'no/such/file.json'"),
    ({"law": "user_law_examples:zero_policy", "policy_file": "x.json"}, r"`controller.policy_file`: expected no "
                                                                        r"file for user_law_examples:zero_policy"),
    ({"law": "user_law_examples:zero_policy", "gains": {"k": 1.0}}, r"`controller.gains`: expected none for the "
                                                                    r"policy user_law_examples:zero_policy"),
    ({"law": "mixed_gain", "policy_file": "x.json"}, r"`controller.policy_file`: expected no policy file for the "
                                                     r"built-in law mixed_gain"),
    ({"law": "wmr_ftc.baselines.kanayama:kanayama", "policy_file": "x.json"},
     r"`controller.policy_file`: expected no policy file for wmr_ftc.baselines.kanayama:kanayama, a numba law"),
])
def test_a_bad_policy_controller_is_refused_naming_the_field(controller, match):
    with pytest.raises(ConfigError, match=match):
        Controller(**controller)


def test_a_factory_that_fails_on_its_file_is_named(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("not json")
    with pytest.raises(ConfigError, match=r"`controller.policy_file`: expected a file user_law_examples:gain_policy "
                                          r"can build its policy from, got .*bad.json.*JSONDecodeError"):
        Controller(law="user_law_examples:gain_policy", policy_file=str(path))


def test_a_campaign_runs_a_policy_beside_a_law_on_the_same_sampled_runs(tmp_path):
    pytest.importorskip("distributed")
    from wmr_ftc.campaign.runner import run_campaign
    from wmr_ftc.campaign.spec import load_spec
    from wmr_ftc.export import campaign_dataset
    base = tmp_path / "base.toml"
    base.write_text(scenario_to_toml(scenario(horizon=1.0)))  # zero_policy leaves e < k at 0.6 s
    (tmp_path / "spec.toml").write_text(f"""
[campaign]
name = "policy"
base = "{base.name}"
controllers = ["mixed_gain", "user_law_examples:paper_law_policy", "user_law_examples:zero_policy"]
runs = 2
seed = 31
engine = "compiled"
[sample."sampled.seed"]
dist = "seed"
""")
    spec = load_spec(tmp_path / "spec.toml")
    assert run_campaign(spec, tmp_path / "store", workers=1, processes=False, progress=False).complete
    rows = campaign_dataset(tmp_path / "store").to_table().to_pylist()
    by = {(r["run"], r["controller"]): r for r in rows}
    for run in range(2):
        law, pol = by[(run, "mixed_gain")], by[(run, "paper_law_policy")]
        assert law["status"] == pol["status"] == "success"
        assert law["iae_e"] == pol["iae_e"] and law["final_e"] == pol["final_e"]  # the same run, bit for bit
        assert by[(run, "zero_policy")]["status"] == "envelope_violation"
