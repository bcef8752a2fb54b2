"""House style that tools can check: no undefined or unused names (pyflakes) and lines of at
most 99 columns in every Python file of the repository."""

import subprocess
import sys

from conftest_ros import REPO


def _python_files():
    out = subprocess.run(['git', 'ls-files', '*.py'], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout.split()
    return [REPO / p for p in out if (REPO / p).is_file()]


def test_pyflakes_finds_nothing():
    run = subprocess.run([sys.executable, '-m', 'pyflakes', *map(str, _python_files())],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


def test_lines_are_at_most_99_columns():
    long = [f'{p.relative_to(REPO)}:{i}' for p in _python_files()
            for i, line in enumerate(p.read_text().splitlines(), 1) if len(line) > 99]
    assert not long, long
