"""Results record what decides their floats, and a resumed run refuses to mix two of them."""

from __future__ import annotations

import json

import pytest

from uno_gym.agents.study.report import environment_lines
from uno_gym.agents.study.run import _open_log
from uno_gym.provenance import command_line, environment, environment_differences, write_json_atomic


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


def test_command_line_names_the_uno_gym_command(monkeypatch):
    assert command_line(["calibrate", "link", "w dir", "--front-end", "uno++-gdc"]) == \
        "uno-gym calibrate link 'w dir' --front-end uno++-gdc"
    monkeypatch.setattr("sys.argv", ["/usr/bin/uno-gym", "policy", "train", "uno_gym/Drive-v0"])
    assert command_line() == "uno-gym policy train uno_gym/Drive-v0"
    assert command_line([], prog="python benchmarks/fuzz.py") == "python benchmarks/fuzz.py"


def test_write_json_atomic_keeps_each_files_format(tmp_path):
    data = {"b": 1, "a": [1.5, None]}
    path = tmp_path / "x.json"
    write_json_atomic(path, data, sort_keys=True, newline=True)
    assert path.read_text() == json.dumps(data, indent=2, sort_keys=True) + "\n"
    write_json_atomic(path, data)
    assert path.read_text() == json.dumps(data, indent=2)
    with pytest.raises(ValueError):
        write_json_atomic(path, {"x": float("nan")}, allow_nan=False)
    assert path.read_text() == json.dumps(data, indent=2) and [p.name for p in tmp_path.iterdir()] == ["x.json"]
