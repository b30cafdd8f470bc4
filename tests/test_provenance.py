"""Results record what decides their floats, and a resumed run refuses to mix two of them."""

from __future__ import annotations

import json

import pytest

from uno_gym.agents.engine.run import _open_log
from uno_gym.agents.report.report import environment_lines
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


# ---------------------------------------------------------------------- the code's git state
def _git(root, *args: str) -> str:
    import subprocess

    return subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True, text=True).stdout.strip()


def _repo(root):
    """A git repository with one commit (code.py); returns HEAD."""
    root.mkdir(parents=True, exist_ok=True)
    _git(root, "init", "-q")
    _git(root, "config", "user.email", "t@example.com")
    _git(root, "config", "user.name", "t")
    _git(root, "config", "commit.gpgsign", "false")
    (root / "code.py").write_text("x = 1\n")
    _git(root, "add", "code.py")
    _git(root, "commit", "-q", "-m", "x")
    return _git(root, "rev-parse", "HEAD")


def test_git_state_names_head_and_uncommitted_paths(tmp_path):
    from uno_gym.provenance import git_state

    head = _repo(tmp_path / "repo")
    assert git_state(tmp_path / "repo") == {"commit": head, "clean": True, "dirty": []}
    assert len(head) == 40
    (tmp_path / "repo" / "code.py").write_text("x = 2\n")  # modified
    (tmp_path / "repo" / "out" / "run").mkdir(parents=True)
    (tmp_path / "repo" / "out" / "run" / "episodes.jsonl").write_text("{}\n")  # untracked, in the run's output
    (tmp_path / "repo" / "new dir").mkdir()
    (tmp_path / "repo" / "new dir" / "helper.py").write_text("")  # untracked: dirty too
    state = git_state(tmp_path / "repo")
    assert state["commit"] == head and state["clean"] is False
    assert set(state["dirty"]) == {"code.py", "out/run/episodes.jsonl", "new dir/helper.py"}
    state = git_state(tmp_path / "repo", exclude=(tmp_path / "repo" / "out",))
    assert set(state["dirty"]) == {"code.py", "new dir/helper.py"}
    _git(tmp_path / "repo", "checkout", "-q", "code.py")
    (tmp_path / "repo" / "new dir" / "helper.py").unlink()
    assert git_state(tmp_path / "repo", exclude=(tmp_path / "repo" / "out" / "run",)) == \
        {"commit": head, "clean": True, "dirty": []}  # only the run's own output is uncommitted
    for i in range(30):
        (tmp_path / "repo" / f"u{i:02d}.txt").write_text("")
    assert len(git_state(tmp_path / "repo")["dirty"]) == 20


def test_git_state_without_a_repository_or_git(tmp_path, monkeypatch):
    from uno_gym.provenance import git_state

    none = {"commit": None, "clean": None, "dirty": []}
    assert git_state(tmp_path) == none  # no repository
    assert git_state(tmp_path / "missing") == none
    _repo(tmp_path / "repo")
    monkeypatch.setenv("PATH", str(tmp_path / "no-bin"))  # no git
    assert git_state(tmp_path / "repo") == none


def test_the_source_root_is_the_checkout_of_the_imported_package():
    from pathlib import Path

    import uno_gym
    from uno_gym.provenance import source_root

    assert source_root() == Path(uno_gym.__file__).resolve().parents[1]
    assert (source_root() / "uno_gym" / "provenance.py").is_file()


# ---------------------------------------------------------------------- what the resume config hashes
def test_resume_config_hashes_each_plugins_source_and_not_the_git_state(tmp_path):
    from uno_gym.agents.engine.run import EvalConfig, study_config
    from uno_gym.plugins import plugin_hashes
    from uno_gym.provenance import config_hash, sha256_file

    policy = tmp_path / "policy.zip"
    policy.write_bytes(b"policy")
    plugin = tmp_path / "my_plugin.py"
    plugin.write_text("X = 1\n")
    cfg = EvalConfig(front_ends=("oracle",), conditions=("fog_0",))
    plain = study_config(cfg, policy, plugins=())
    assert "plugins_sha256" not in plain and "git" not in plain  # plugin-free runs hash as before; git never
    with_plugin = study_config(cfg, policy, plugins=(str(plugin),))
    assert list(with_plugin["plugins_sha256"].values()) == [sha256_file(plugin)]
    assert plugin_hashes(["json"]) == {"json": sha256_file(json.__file__)}  # a module name: its __file__
    (tmp_path / "out").mkdir()
    _open_log(tmp_path / "out", with_plugin, config_hash(with_plugin), resume=False, env={})
    plugin.write_text("X = 2  # edited\n")
    edited = study_config(cfg, policy, plugins=(str(plugin),))
    assert config_hash(edited) != config_hash(with_plugin)
    with pytest.raises(ValueError, match=r"different config \(differs in \['plugins_sha256'\]\); plugins_sha256: "
                                         r"recorded"):
        _open_log(tmp_path / "out", edited, config_hash(edited), resume=True, env={})


def test_a_protocol_run_hashes_its_protocol_into_the_resume_config(tmp_path):
    from uno_gym.agents.engine.run import EvalConfig, study_config
    from uno_gym.provenance import config_hash

    policy = tmp_path / "policy.zip"
    policy.write_bytes(b"policy")
    cfg = EvalConfig(front_ends=("oracle",), conditions=("fog_0",))
    rec = {"file": "p.md", "version": "v", "sha256": "a" * 64, "frozen_commit": "1234567"}
    study = study_config(cfg, policy, plugins=(), protocol=rec)
    assert study["protocol"] == {"sha256": "a" * 64, "frozen_commit": "1234567"}
    _open_log(tmp_path, study, config_hash(study), resume=False, env={})
    for change in ({"sha256": "b" * 64}, {"frozen_commit": "7654321"}):
        other = study_config(cfg, policy, plugins=(), protocol={**rec, **change})
        with pytest.raises(ValueError, match=r"differs in \['protocol'\]\); protocol: recorded \{'sha256': 'a{64}', "
                                             r"'frozen_commit': '1234567'\}, now"):
            _open_log(tmp_path, other, config_hash(other), resume=True, env={})
