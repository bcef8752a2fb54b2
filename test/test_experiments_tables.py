"""``tables.md`` (experiments/tables.py): the committed full run's tables are what
:func:`tables_markdown` makes of its report, cell by cell beside the paper's numbers."""

import json

from grinding_force_estimator.experiments.cases import REPORT_MODELS
from grinding_force_estimator.experiments.paper import CASE_TITLES, PAPER
from grinding_force_estimator.experiments.tables import tables_markdown

from conftest_ros import REPO

FULL = REPO / 'results' / 'full'


def test_committed_tables_are_made_from_the_committed_report():
    report = json.loads((FULL / 'report.json').read_text())
    text = tables_markdown(report)
    assert text == (FULL / 'tables.md').read_text()
    # the main table: ours first, the paper's in parentheses, in the models' order
    for case, title in CASE_TITLES.items():
        (row,) = [ln for ln in text.splitlines() if ln.startswith(f'| {title} |')]
        cells = [c.strip() for c in row.strip('|').split('|')][1:]
        want = []
        for m in REPORT_MODELS:
            paper = PAPER['rmse'][case].get(m)
            want.append(f'{report["rmse"][case][m]:.3f} '
                        f'({"-" if paper is None else format(paper, ".3f")})')
        assert cells == want, (case, cells)
    held = sum(p['holds'] for p in report['patterns'].values())
    assert text.count('\n- [x] ') == held and text.count('\n- [ ] ') == 15 - held
