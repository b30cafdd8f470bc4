"""Results record what decides their floats, and a resumed run refuses to mix two of them."""

from __future__ import annotations

import json

import pytest

from uno_gym.agents.study.report import environment_lines
from uno_gym.agents.study.run import _open_log
from uno_gym.provenance import environment, environment_differences


def test_environment_names_versions_cpu_backend_and_threads():
    env = environment("onnxruntime", threads=3)
    assert {"torch", "onnxruntime", "mujoco", "numpy", "gymnasium"} <= set(env["versions"])
    assert env["cpu"]["machine"] and isinstance(env["cpu"]["vector_flags"], list)
    assert env["perception_backend"] == "onnxruntime" and env["threads"] == 3
    assert environment_differences(env, json.loads(json.dumps(env))) == []
    lines = environment_lines(env)
    assert any("onnxruntime" in line for line in lines) and any("threads: 3" in line for line in lines)


def test_environment_differences_name_what_differs():
    a = environment("onnxruntime", threads=1)
    b = json.loads(json.dumps(a))
    b["versions"]["torch"], b["perception_backend"] = "9.9.9", "eager"
    assert environment_differences(a, b) == ["perception_backend: 'onnxruntime' -> 'eager'",
                                             f"versions.torch: {a['versions']['torch']!r} -> '9.9.9'"]
    assert environment_differences(None, b)  # a run that recorded nothing never matches


def test_resume_refuses_another_environment(tmp_path):
    study, env = {"env_id": "uno_gym/Drive-v0"}, environment("onnxruntime", threads=1)
    log, done = _open_log(tmp_path, study, "abc", resume=False, env=env)
    assert done == {} and json.loads((tmp_path / "run.json").read_text())["environment"] == env
    _open_log(tmp_path, study, "abc", resume=True, env=env)  # the same environment resumes
    other = json.loads(json.dumps(env))
    other["cpu"]["vector_flags"] = ["asimd"]
    with pytest.raises(ValueError, match=r"another environment \(cpu.vector_flags"):
        _open_log(tmp_path, study, "abc", resume=True, env=other)
