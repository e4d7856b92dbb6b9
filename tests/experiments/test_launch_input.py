"""Bad input to the launcher fails before any process starts, with the loader's own message,
and leaves no run directory behind."""

from experiments.__main__ import main


def test_a_missing_arena_file_is_refused_before_anything_starts(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["swarm", "2", "--arena", str(tmp_path / "nonexistent.json"), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert "nonexistent.json: no such arena file (packaged arenas: hard, medium)" in err
    assert not out.exists() and "world exited" not in err


def test_a_malformed_arena_file_is_refused_naming_the_file(tmp_path, capsys):
    arena = tmp_path / "broken.json"
    arena.write_text("{not json")
    code = main(["swarm", "2", "--arena", str(arena), "--out", str(tmp_path / "run")])
    assert code == 2 and f"{arena}: not a readable JSON file" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_an_unknown_config_key_is_refused_naming_it(tmp_path, capsys):
    cfg = tmp_path / "config.toml"
    cfg.write_text("[run]\nevaluations = 3\nstepz = 10\n")
    code = main(["swarm", "2", "--config", str(cfg), "--out", str(tmp_path / "run")])
    assert code == 2 and "stepz" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_a_negative_sms_recording_period_is_refused_naming_the_key(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["swarm", "2", "--record-sms-every", "-1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "record_sms_every must be an integer >= 0, got -1" in err
    assert not out.exists()
    cfg = tmp_path / "config.toml"  # the same from a config file's [swarm] table
    cfg.write_text('[swarm]\nrecord_sms_every = "often"\n')
    assert main(["swarm", "2", "--config", str(cfg), "--out", str(out)]) == 2
    assert "record_sms_every must be an integer >= 0, got 'often'" in capsys.readouterr().err


def test_a_negative_or_nan_observer_grace_is_refused(tmp_path, capsys):
    for value in ("-1", "nan"):
        out = tmp_path / f"run{value}"
        code = main(["swarm", "2", "--observer-grace", value, "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and f"--observer-grace must be >= 0 seconds, got {float(value)}" in err
        assert not out.exists()


def test_a_missing_secure_directory_is_refused_saying_how_to_make_one(tmp_path, capsys):
    code = main(["swarm", "2", "--secure", str(tmp_path / "nope"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "no world.json5" in err and "experiments secure" in err
    assert not (tmp_path / "r").exists()


def test_robot_id_specs_and_the_agents_of_a_host():
    import pytest

    from operations.roles import host_plan, parse_robot_ids
    from swarm_protocol.errors import ConfigError
    from swarm_protocol.keys import agent_plan

    assert parse_robot_ids("0-3") == [0, 1, 2, 3]
    assert parse_robot_ids("6-7,0,1") == [0, 1, 6, 7]
    for bad in ("3-1", "a", "1-", ""):
        with pytest.raises(ConfigError, match="--robot-ids"):
            parse_robot_ids(bad)
    # a host's agents are named and grouped as a one-host run's (and a secured deployment's)
    assert host_plan(parse_robot_ids("4-7"), 2) == {"agent-4": (4, 5), "agent-6": (6, 7)}
    assert host_plan(list(range(8)), 4) == agent_plan(2, 4)
    with pytest.raises(ConfigError, match="not 2 consecutive robots"):
        host_plan([0, 2], 2)


def test_each_role_refuses_the_options_of_the_other(tmp_path, capsys):
    out = str(tmp_path / "r")
    assert main(["swarm", "--role", "world", "--out", out]) == 2
    assert "needs N" in capsys.readouterr().err
    assert main(["swarm", "2", "--role", "world", "--robot-ids", "0-1", "--out", out]) == 2
    assert "--robot-ids is for --role agents" in capsys.readouterr().err
    assert main(["swarm", "--role", "agents", "--robot-ids", "0-1", "--out", out]) == 2
    assert "needs --run-id" in capsys.readouterr().err
    args = ["swarm", "--role", "agents", "--robot-ids", "0-1", "--run-id", "x", "--out", out]
    assert main(args) == 2 and "needs --connect" in capsys.readouterr().err
    assert main(["swarm", "2", *args[1:]]) == 2
    assert "takes no N" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
