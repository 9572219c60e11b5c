"""The config package's structure: one ``load``, typed file references, the registered platform check."""

import ast
import json
from pathlib import Path

import pytest

import vk.config
from vk.config import (
    KINDS,
    ConfigError,
    EvalConfig,
    MpcConfig,
    PlatformConfig,
    load,
    load_eval,
    load_mpc,
    load_plant,
    load_platform,
    load_scenario,
    load_train,
    load_vboc,
    presets,
)
from vk.config.base import checks

WRAPPERS = {
    "platform": load_platform,
    "scenario": load_scenario,
    "vboc": load_vboc,
    "train": load_train,
    "mpc": load_mpc,
    "plant": load_plant,
    "eval": load_eval,
}


def fields(exc: ConfigError) -> dict[str, str]:
    return dict(exc.errors)


@pytest.mark.parametrize("kind", sorted(WRAPPERS))
def test_one_load_for_every_kind_and_the_wrappers_agree(kind):
    assert presets(kind)
    for name in presets(kind):
        cfg = load(kind, name)
        assert isinstance(cfg, KINDS[kind]) and cfg == WRAPPERS[kind](name)


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown config kind 'robot'"):
        load("robot", "paper")


def test_the_package_imports_nothing_else_from_vk():
    for path in Path(vk.config.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            names += [node.module] if isinstance(node, ast.ImportFrom) and node.module else []
            for name in names:
                assert not name.startswith("vk") or name.startswith("vk.config"), (path.name, name)
    base = Path(vk.config.__file__).parent / "base.py"
    imported = [n.module for n in ast.walk(ast.parse(base.read_text())) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in imported if m and m.startswith("vk")]


def test_the_model_registers_the_platform_physics_check():
    from vk.model.hexarotor import platform_problems

    assert platform_problems in checks(PlatformConfig)


def test_a_platform_that_is_not_fully_actuated_fails_wherever_it_is_loaded(tmp_path):
    (tmp_path / "flat.yaml").write_text("name: flat\nextends: alpha-ted6r\ntilt_deg: 0.0\n")
    with pytest.raises(ConfigError) as info:
        load_platform(tmp_path / "flat.yaml")
    assert "not fully actuated" in fields(info.value)["tilt_deg"]
    scenario = tmp_path / "s.yaml"
    scenario.write_text("name: s\ntarget: [1, 0, 1, 0, 0, 0]\nplatform: {extends: alpha-ted6r, tilt_deg: 0.0}\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario)
    assert "not fully actuated" in fields(info.value)["platform.tilt_deg"]
    scenario.write_text("name: s\ntarget: [1, 0, 1, 0, 0, 0]\nplatform: flat.yaml\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(scenario)
    assert "not fully actuated" in fields(info.value)["platform"]


def test_file_references_are_relative_to_the_file_naming_them(tmp_path, monkeypatch):
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    (tmp_path / "a" / "base.yaml").write_text("name: base\nextends: alpha-ted6r\nmass: 4.0\n")
    (sub / "heavy.yaml").write_text("name: heavy\nextends: ../base.yaml\ninertia: [0.2, 0.2, 0.3]\n")
    (sub / "obs.json").write_text(json.dumps([{"center": [3, 0, 0], "size": [1, 1, 1]}]))
    (sub / "s.yaml").write_text("name: s\ntarget: [1, 0, 1, 0, 0, 0]\nplatform: heavy.yaml\nobstacles: obs.json\n")
    (sub / "lay.json").write_text("[]")
    (sub / "e.yaml").write_text("name: e\nlayout_file: lay.json\nplatform: {extends: heavy.yaml, mass: 5.0}\n")
    monkeypatch.chdir(tmp_path)  # not the folder of any file
    sc = load_scenario(sub / "s.yaml")
    assert sc.platform.mass == 4.0 and sc.platform.inertia == (0.2, 0.2, 0.3) and sc.platform.extends == "../base.yaml"
    assert sc.obstacles[0].center == (3.0, 0.0, 0.0)
    ev = load_eval(Path("a/b/e.yaml"))
    assert ev.layout_file == str((sub / "lay.json").resolve())
    assert ev.platform.mass == 5.0 and ev.platform.inertia == (0.2, 0.2, 0.3)
    # built in Python (no file, no base folder): every platform field has its default, paths stay as given
    assert PlatformConfig(mass=4.0).inertia == PlatformConfig().inertia
    assert EvalConfig(name="e", layout_file="lay.json").layout_file == "lay.json"


def test_extends_is_shown_but_not_dumped(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("name: heavy\nextends: alpha-ted6r\nmass: 4.0\n")
    cfg = load_platform(path)
    assert cfg.extends == "alpha-ted6r" and "extends" not in cfg.model_dump(mode="json")


def test_the_input_weight_reads_r_or_input_weight(tmp_path):
    assert load_mpc("paper").input_weight == 1.0
    path = tmp_path / "m.yaml"
    for key in ("r", "input_weight"):
        path.write_text(f"{key}: 2.5\n")
        assert load_mpc(path).input_weight == 2.5
        path.write_text(f"{key}: -1\n")
        with pytest.raises(ConfigError) as info:
            load_mpc(path)
        assert "greater than 0" in fields(info.value)[key]
    assert MpcConfig(r=3.0) == MpcConfig(input_weight=3.0)
    path.write_text("r: 1.0\ninput_weight: 2.0\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_mpc(path)


def test_dataset_config_hashes_are_unchanged():
    from vk.service.datasets import config_hash

    # the pinned hashes of the presets with the IPOPT VBOC solver: a dataset's identity, which the layout of the
    # config code must not change
    ipopt = {"solver": "ipopt"}
    for name, digest in (("quick", "e2329b72b755"), ("paper", "1fd572141ada")):
        cfg = load_vboc(name)
        assert config_hash(cfg.model_copy(update={"ocp": cfg.ocp.model_copy(update=ipopt)})) == digest
    # with the default VBOC solver (fatrop): another solver, another dataset
    assert config_hash(load_vboc("quick")) == "bc44d320c9b3"
    assert config_hash(load_vboc("paper")) == "bd0de89765c7"
