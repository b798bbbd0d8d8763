"""Typed stage params (drops_core.pipeline.params): defaults in one dataclass, pipeline.yaml / profile / --set
layered on top, loud errors, `drops params`; and the provider registry."""

import pytest
from click.testing import CliRunner

from drops_core.cli import cli
from drops_core.errors import DropsError
from drops_core.pipeline.config import load_pipeline, stage_config
from drops_core.pipeline.params import describe, field_help
from drops_core.registry import Registry

TOY_PARAMS = """
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True, kw_only=True)
class Weights:
    photo: float = 1.0  # photometric weight
    track: float = 0.5  # 2D track weight


@dataclass(frozen=True, kw_only=True)
class Params:
    iterations: int  # steps of the fit
    # where the depth comes from:
    # scene or none
    provider: str
    lr: float = 0.01  # learning rate
    mode: str | None = None
    weights: Weights = field(default_factory=Weights)


def run(ctx):
    (ctx.out / "x.txt").write_text(str(ctx.config.iterations))
"""

PIPELINE = """
version: 1
profiles:
  cpu: {device: cpu, params: {}}
  big: {device: cpu, params: {toy: {iterations: 100, weights: {track: 2}}}}
stages:
  toy:
    module: toy_stage
    needs: []
    params: {iterations: 5, provider: scene}
    outs: [x.txt]
"""


@pytest.fixture
def toy(tmp_path, monkeypatch):
    (tmp_path / "toy_stage.py").write_text(TOY_PARAMS)
    monkeypatch.syspath_prepend(str(tmp_path))
    path = tmp_path / "pipeline.yaml"
    path.write_text(PIPELINE)
    return path


def test_layers_resolve_in_order(toy):
    spec = load_pipeline(toy).stages["toy"]
    assert spec.params == {
        "iterations": 5,
        "provider": "scene",
        "lr": 0.01,
        "mode": None,
        "weights": {"photo": 1.0, "track": 0.5},
    }
    big = load_pipeline(toy, profile="big", overrides=["toy.lr=0.1", "toy.weights.photo=3"]).stages["toy"]
    assert big.params["iterations"] == 100 and big.params["lr"] == 0.1
    assert big.params["weights"] == {"photo": 3.0, "track": 2.0}
    assert isinstance(big.params["weights"]["track"], float)  # an int where a float is expected becomes a float
    cfg = big.typed_params()
    assert cfg.weights.photo == 3.0 and cfg.iterations == 100
    assert big.param_sources["iterations"] == "profile 'big'"
    assert big.param_sources["lr"] == "--set" and big.param_sources["provider"] == "pipeline.yaml"


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["toy.nope=1"], r"unknown param 'nope' \(known: iterations, lr, mode, provider, weights\)"),
        (["toy.weights.depth=1"], r"unknown param 'depth' \(known: photo, track\)"),
        (["toy.iterations=many"], r"toy.*iterations: 'many' is not a int"),
        (["toy.mode=3"], r"mode: 3 is not a str or null"),
        (["other.x=1"], r"unknown stage 'other'"),
        (["toy.weights={}"], r"'weights' is a param group; an empty one changes nothing"),
    ],
)
def test_bad_overrides_fail_loudly(toy, overrides, match):
    with pytest.raises(DropsError, match=match):
        load_pipeline(toy, overrides=overrides)


def test_unknown_key_in_pipeline_yaml_and_missing_tuned_value(toy):
    toy.write_text(PIPELINE.replace("provider: scene}", "provider: scene, lr_typo: 1}"))
    with pytest.raises(DropsError, match=r"pipeline.yaml toy: unknown param 'lr_typo'"):
        load_pipeline(toy)
    toy.write_text(PIPELINE.replace(", provider: scene}", "}"))
    with pytest.raises(DropsError, match=r"param 'provider' has no value.*set it in pipeline.yaml"):
        load_pipeline(toy)


def test_help_comes_from_the_source_comments(toy):
    import toy_stage

    helps = field_help(toy_stage.Params)
    assert helps["iterations"] == "steps of the fit"
    assert helps["provider"] == "where the depth comes from: scene or none"
    assert "mode" not in helps
    rows = {r["name"]: r for r in describe(toy_stage.Params, load_pipeline(toy).stages["toy"].params)}
    assert rows["weights.track"]["help"] == "2D track weight" and rows["weights.track"]["default"] == 0.5
    assert rows["iterations"]["source"] == "pipeline.yaml" and rows["lr"]["source"] == "default"


def test_params_cli(toy):
    out = CliRunner().invoke(cli, ["params", "toy", "--pipeline", str(toy), "--set", "toy.lr=0.2"])
    assert out.exit_code == 0, out.output
    assert "lr" in out.output and "0.2  (--set; default 0.01)" in out.output and "learning rate" in out.output
    same = CliRunner().invoke(cli, ["stage", "toy", "--help-params", "--pipeline", str(toy), "--set", "toy.lr=0.2"])
    assert same.exit_code == 0 and same.output == out.output
    bad = CliRunner().invoke(cli, ["params", "nope", "--pipeline", str(toy)])
    assert bad.exit_code != 0 and "unknown stage 'nope'" in bad.output


def test_stage_config_overlays_values(toy):
    cfg = stage_config("toy", pipeline_path=toy, lr=0.5, weights={"track": 1.0})
    assert cfg.lr == 0.5 and cfg.weights.track == 1.0 and cfg.weights.photo == 1.0 and cfg.iterations == 5
    with pytest.raises(DropsError, match="unknown param 'lrr'"):
        stage_config("toy", pipeline_path=toy, lrr=1)


def test_registry_names_and_errors():
    reg = Registry("depth")

    @reg.register("scene")
    def from_scene():
        return 1

    assert reg.get("scene") is from_scene and reg.names() == ["scene"] and "scene" in reg
    with pytest.raises(DropsError, match=r"unknown depth provider 'sgbm' \(known: scene\)"):
        reg.get("sgbm")
    with pytest.raises(DropsError, match="registered twice"):
        reg.register("scene")(from_scene)


def test_every_drops_stage_has_documented_params():
    """Each stage of the project's pipeline has a Params dataclass whose every field says what it means."""
    cfg = load_pipeline()
    for name, spec in cfg.stages.items():
        assert spec.params_class is not None, f"{name}: no Params"
        undocumented = [r["name"] for r in describe(spec.params_class, spec.params) if not r["help"]]
        assert not undocumented, f"{name}: fields without a comment: {undocumented}"
    paper = load_pipeline(profile="paper")
    assert paper.stages["dmp_fit"].params["iterations"] == 50000


def test_pipeline_yaml_writes_exactly_the_tuned_params():
    """pipeline.yaml's stage params are the fields without a default, so no default is written twice."""
    import dataclasses

    import yaml

    from drops_core.pipeline.config import DEFAULT_PIPELINE

    raw = yaml.safe_load(DEFAULT_PIPELINE.read_text())["stages"]
    for name, spec in load_pipeline().stages.items():
        required = {
            f.name
            for f in dataclasses.fields(spec.params_class)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        }
        assert set(raw[name].get("params") or {}) == required, name


def test_status_lists_each_stages_providers(tiny_scene, tmp_path, monkeypatch):
    """`drops status` names every provider a stage's registry holds (text and --json)."""
    import json

    from stages import virtual_stereo

    monkeypatch.setenv("DROPS_ARTIFACTS", str(tmp_path / "store"))
    res = CliRunner().invoke(cli, ["status", str(tiny_scene), "--json"])
    assert res.exit_code == 0, res.output
    providers = {s["stage"]: s["providers"] for s in json.loads(res.output)["stages"]}
    assert providers["dmp_fit"] == ["dmp", "mlp", "direct"]
    assert {"3dgs", "ply"} <= set(providers["prescan_3dgs"]) and "stereo" in providers["depth"]
    assert providers["virtual_stereo"] == virtual_stereo.PROVIDERS.names()
    text = CliRunner().invoke(cli, ["status", str(tiny_scene)]).output
    assert f"providers: {', '.join(virtual_stereo.PROVIDERS.names())}" in text
