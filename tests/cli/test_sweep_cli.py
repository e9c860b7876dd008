"""``ttavo sweep`` options: one-line errors (exit 2), export to stdout or a file."""

from __future__ import annotations

from sweep_data import SMOKE, cli_main, tiny


def test_command_line_errors(tmp_path, capsys):
    assert cli_main([str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: (file): file not found" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--export", "8"]) == 2
    assert "--export: scenario index must be in 0..7" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--export", "0", "--point", "nope"]) == 2
    assert "--point" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--bogus"]) == 2
    assert "error: command line:" in capsys.readouterr().err
    params = tmp_path / "p.toml"
    params.write_text("[params]\nhorizon = -1.0\n")
    assert cli_main([str(SMOKE), "--params", str(params)]) == 2
    assert f"error: {params}: params.horizon: must be > 0" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--export", "0", "--resume"]) == 2
    assert "--resume: not with --export" in capsys.readouterr().err
    assert cli_main([str(SMOKE), "--devices", "0"]) == 2
    assert "--devices: must be ≥ 1, got 0" in capsys.readouterr().err


def test_export_to_stdout_and_file(tmp_path, capsys):
    path = tiny(tmp_path, "[grid]\nplanner = ['tta-vo', 'basic-vo']\n")
    assert cli_main([str(path), "--export", "1", "--point", "basic-vo"]) == 0
    text = capsys.readouterr().out
    assert (
        text.startswith("# Exported from sweep 'tiny'") and "point 1 (basic-vo)" in text
    )
    out = tmp_path / "s1.toml"
    assert (
        cli_main([str(path), "--export", "1", "--point", "1", "--out", str(out)]) == 0
    )
    assert "scenario 1 written to" in capsys.readouterr().err
    assert out.read_text() == text
    assert cli_main([str(path), "--export", "0", "--out", str(tmp_path / "no/x")]) == 2
    assert "--out: No such file or directory" in capsys.readouterr().err
