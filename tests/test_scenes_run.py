"""Running a scene (`tumbler_ode.scenes.run`): file names and cost from the plan, a step that
writes other files fails the run, a failed run leaves nothing that looks complete, the
manifest.
"""

from __future__ import annotations

import json

import pytest
from scene_helpers import SCENES, SMALL, base_scene, written

from tumbler_ode import cli, scenes


def test_runner_takes_file_names_and_cost_from_the_plan(monkeypatch, tmp_path):
    """The plan is the only description of a step: a plan that lists other figure formats
    gets those files, and the manifest records the plan's cost."""
    import dataclasses

    cls = scenes.OUTPUTS["pattern"]
    real = cls.plan

    def plan(self, scene, ctx):
        return dataclasses.replace(real(self, scene, ctx), files=("pattern.svg",), maps=12345)

    monkeypatch.setattr(cls, "plan", plan)
    s = scenes.parse_scene(base_scene(outputs={"pattern": {"M": 2, "periods": 1}}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == {"pattern.svg", "manifest.json"}
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["steps"][0]["maps"] == m["plan"][0]["maps"] == 12345
    assert m["steps"][0]["files"] == ["pattern.svg"]


@pytest.mark.parametrize("extra", [True, False], ids=["unplanned file", "missing file"])
def test_a_step_that_does_not_write_its_planned_files_fails_the_run(extra, monkeypatch,
                                                                    tmp_path):
    cls = scenes.OUTPUTS["intensity"]
    real = cls.run

    def run(self, step, scene, eng, tmp):
        summary = real(self, step, scene, eng, tmp)
        if extra:
            (tmp / "stray.txt").write_text("not in the plan")
        else:
            (tmp / "intensity.csv").unlink()
        return summary

    monkeypatch.setattr(cls, "run", run)
    s = scenes.parse_scene(base_scene(), "scene.toml")
    with pytest.raises(RuntimeError, match="step intensity wrote .* its plan lists"):
        scenes.run_scene(s, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_failed_run_leaves_no_output_looking_complete(monkeypatch, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["run", str(SCENES / "fig2b.toml"), "--out", str(out)] + sum(
        (["--set", s] for s in SMALL), [])
    assert cli.main(args) == 0
    good = json.loads((out / "fig2b" / "manifest.json").read_text())
    capsys.readouterr()

    def fail(*a, **k):
        raise RuntimeError("simulated solver failure")

    monkeypatch.setattr(scenes.OUTPUTS["poincare"], "run", fail)  # after intensity, pattern
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "run failed" in err and "simulated solver failure" in err and err.count("\n") == 1
    # the earlier complete output is untouched, and no partial folder is left behind
    assert json.loads((out / "fig2b" / "manifest.json").read_text()) == good
    assert sorted(p.name for p in out.iterdir()) == ["fig2b"]
    # a first run that fails leaves nothing at all
    assert cli.main(args[:3] + [str(tmp_path / "fresh")] + args[4:]) == 2
    assert list((tmp_path / "fresh").iterdir()) == []


def test_out_folder_that_is_not_a_scene_output_is_refused(tmp_path):
    (tmp_path / "fig2b").mkdir()
    (tmp_path / "fig2b" / "precious.txt").write_text("keep me")
    s = scenes.load_scene(SCENES / "fig2b.toml", SMALL)
    with pytest.raises(scenes.SceneError, match=r"--out: .* not the output folder of a scene"):
        scenes.run_scene(s, tmp_path)
    assert (tmp_path / "fig2b" / "precious.txt").read_text() == "keep me"


def test_manifest_records_scene_versions_plan_timings(tmp_path):
    s = scenes.parse_scene(base_scene(description="demo"), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["scene"]["protocol"]["theta_z_deg"] == 45.0 and m["scene"]["description"] == "demo"
    assert m["scene"]["name"] == "scene" and m["scene"]["method"] == {"kind": "exact"}
    assert m["versions"]["tumbler_ode"] and m["versions"]["jax"]
    assert m["plan"][0]["name"] == "intensity" and m["steps"][0]["maps"] == 2 * 3 * 64
    assert set(m["timings"]) == {"total_s", "intensity"}
    assert m["files"][-1] == "manifest.json" and m["complete"] is True
    # the recorded scene is a complete, valid scene that reproduces itself
    assert scenes.parse_scene(m["scene"], "manifest.json").as_dict() == m["scene"]
