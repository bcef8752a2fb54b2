"""The gfe command line: every subcommand documents itself; errors exit non-zero cleanly."""

import subprocess
import sys

import pytest

from grinding_force_estimator import cli


def test_top_level_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(['--help'])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


@pytest.mark.parametrize('name', cli.COMMANDS)
def test_subcommand_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([name, '--help'])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f'gfe {name}' in out
    assert len(out.splitlines()) >= 3


def test_python_dash_m_entry_point():
    proc = subprocess.run([sys.executable, '-m', 'grinding_force_estimator', '--help'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    assert 'simulate' in proc.stdout


def test_missing_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([])
    assert exc.value.code == 2


def test_bench_rejects_bad_arguments(capsys):
    assert cli.main(['bench', 'features', '--calls', '5']) == 2
    assert '--calls=5' in capsys.readouterr().err
