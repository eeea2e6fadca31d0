"""The method registry: typed ``method.options`` (one line for a typo or a wrong type, for every
method, before any job starts) and the Policy protocol that every builder's policy satisfies."""
from dataclasses import asdict, fields
from typing import Optional, get_type_hints

import pytest
from omegaconf import OmegaConf

from conftest import compose
from ssr.core.config import CONF_DIR, load_env, load_profile
from ssr.methods import METHODS, MethodSpec, build_method
from ssr.methods.protocol import Policy

CONF_METHODS = sorted(p.stem for p in (CONF_DIR / "method").glob("*.yaml") if p.stem != "all")
# a wrong value for each field type (the keys are the hints get_type_hints gives: schema fields keep Optional)
BAD_VALUE = {bool: "maybe", float: "abc", str: "nope", Optional[str]: "[1,2]", Optional[list[str]]: "abc"}  # noqa: UP045


def test_every_method_yaml_lists_its_options_dataclass():
    """Same keys, order and defaults: a trial's fingerprint holds the options as the yaml gives them,
    so typing them changes no fingerprint."""
    assert set(CONF_METHODS) == set(METHODS)
    for name in CONF_METHODS:
        given = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "method" / f"{name}.yaml").options)
        assert list(given.items()) == list(asdict(METHODS[name].options()).items()), name


@pytest.mark.parametrize("method", CONF_METHODS)
def test_a_misspelt_option_is_one_line_naming_the_valid_keys(method, capsys, tmp_path):
    from ssr.harness.sweeper import BadInput, check_command_line
    from ssr.sweep import APP, resolve

    valid = [f.name for f in fields(METHODS[method].options)]
    want = (f"method.options.no_such_option: {method} has no such option; "
            + (f"valid: {', '.join(valid)}" if valid else "it takes none"))
    with pytest.raises(SystemExit) as e:     # without +: caught before Hydra composes the config
        check_command_line([f"method={method}", "fold=row", "method.options.no_such_option=1"], APP)
    assert e.value.code == 2 and capsys.readouterr().err == f"error: {want}\n"
    with pytest.raises(BadInput) as e:       # with +: it composes, and the job's check refuses it
        resolve(compose("sweep", f"method={method}", "fold=row", "profile=smoke", f"out={tmp_path}",
                        "+method.options.no_such_option=1"))
    assert str(e.value) == want


@pytest.mark.parametrize("method,key,value", [(m, key, BAD_VALUE[hint]) for m in CONF_METHODS
                                               for key, hint in get_type_hints(METHODS[m].options).items()])
def test_an_ill_typed_option_is_one_line_naming_it(method, key, value, tmp_path):
    from ssr.sweep import BadInput, resolve

    with pytest.raises(BadInput) as e:
        resolve(compose("sweep", f"method={method}", "fold=row", "profile=smoke", f"out={tmp_path}",
                        f"method.options.{key}={value}"))
    assert str(e.value).startswith(f"method.options.{key}=") and "\n" not in str(e.value)


def test_options_are_typed_and_checked_in_python_too():
    from ssr.methods import method_options
    from ssr.methods.options import OptionsError
    from ssr.methods.see_spot_run.options import FINETUNED_LAYERS
    from ssr.methods.spotq.finetune import Layers

    assert method_options("ssr_ccd", {"smooth_sigma_px": 1, "masks": "false"}).smooth_sigma_px == 1.0
    assert method_options("ssr_ccd_ft", {"checkpoint_dir": CONF_DIR}).checkpoint_dir == str(CONF_DIR)
    with pytest.raises(OptionsError, match=r"^method.options.finetune='heads': valid: all, head$"):
        method_options("ssr_l2cd_ft", {"finetune": "heads"})
    assert FINETUNED_LAYERS == tuple(layer.value for layer in Layers)


def test_every_builder_returns_a_policy_with_its_costs_and_hashes():
    profile, env = load_profile("smoke"), load_env("sim")
    demos = {"demo-row-0", "demo-row-1"}
    want = {"ssr_ccd": ({"spotq-stack", "spotq-unstack", "spotq-vertical_square"}, demos),
            "ssr_l2cd": ({"spotq-stack", "spotq-unstack", "spotq-vertical_square"}, demos),
            "spot_q": ({"spotq-row"}, set()), "transporter": ({"transporter"}, set()),
            "oracle": (set(), set()), "random": (set(), set())}   # the _ft methods: tests/test_finetune.py
    for name, (checkpoints, demo_files) in want.items():
        policy = build_method(name, "row", profile, env)
        assert isinstance(policy, Policy), name
        assert set(policy.checkpoint_hashes) == checkpoints and set(policy.demo_hashes) == demo_files, name
        assert all(len(h) == 64 for h in (*policy.checkpoint_hashes.values(), *policy.demo_hashes.values())), name
        learned = name in ("spot_q", "transporter")
        annotated = name not in ("oracle", "random")
        assert (policy.train_steps > 0) == learned and (policy.annotated_actions > 0) == annotated


def test_a_builder_that_returns_no_policy_is_refused(monkeypatch):
    monkeypatch.setitem(METHODS, "stub", MethodSpec(lambda *args: object()))
    with pytest.raises(TypeError,
                       match="method stub's builder returned object, which is not an ssr.methods.protocol.Policy"):
        build_method("stub", "row", load_profile("smoke"))
