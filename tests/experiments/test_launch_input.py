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


def test_a_missing_secure_directory_is_refused_saying_how_to_make_one(tmp_path, capsys):
    code = main(["swarm", "2", "--secure", str(tmp_path / "nope"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "no world.json5" in err and "experiments secure" in err
    assert not (tmp_path / "r").exists()
