"""The whole demo (demo/session.py) through a runner: every run analysed, bags, figures and
the summary written; the runner's mode and notes lead the summary. A constructed recording
stands in for the loop (the loops themselves: test_demo_offline.py, test_nodes_demo_run.py)."""

import json

import numpy as np

from grinding_force_estimator.io import bags
from grinding_force_estimator.demo.config import DemoConfig
from grinding_force_estimator.demo.session import run_demo

from demo_shared import SHORT, recording, shipped_model
from grinding_force_estimator.io import topics


class _Runner:
    mode = 'test'

    def __init__(self):
        self.calls = []

    def run(self, config, spec, model_file, out_dir, progress):
        self.calls.append((spec['name'], model_file.name, out_dir))
        bias = 0.0 if spec['feedback'] == 'estimated' else spec['offset_n']
        return recording(config, config.force_command_n - spec['offset_n'] / 4, bias)[0]

    def label(self, config):
        return 'test label'

    def notes(self, config):
        return ['the test runner']


def test_run_demo_writes_every_run_through_the_runner(tmp_path):
    cfg = DemoConfig(**SHORT)
    runner, out, said = _Runner(), tmp_path / 'demo', []
    specs = [{'name': 'conventional_offset_2N', 'feedback': 'conventional', 'offset_n': 2.0},
             {'name': 'estimated_offset_2N', 'feedback': 'estimated', 'offset_n': 2.0}]
    doc = run_demo(out, cfg, model_path=shipped_model(), runner=runner, progress=said.append,
                   runs=specs)
    assert [c[0] for c in runner.calls] == [s['name'] for s in specs]
    assert {c[1] for c in runner.calls} == {'fused_demo.npz'} and runner.calls[0][2] == out
    assert [r['name'] for r in doc['runs']] == [s['name'] for s in specs]
    conv, est = doc['runs']
    assert conv['feedback_mean_error_n'] == 2.0 and est['feedback_mean_error_n'] == 0.0
    assert conv['mean_error_n'] == est['mean_error_n'] == -0.5
    assert doc['mode'] == 'test label' and doc['notes'][0] == 'the test runner'
    assert doc['model']['estimator'] == 'fused'
    on_disk = json.loads((out / 'summary.json').read_text())
    assert on_disk['runs'] == json.loads(json.dumps(doc['runs']))
    md = (out / 'summary.md').read_text()
    assert md.count('_offset_2N |') == 2 and '- the test runner' in md
    for name in ('forces.png', 'depth_maps.png', 'depth_profiles.png'):
        assert (out / name).read_bytes()[:4] == b'\x89PNG' and (out / name).stat().st_size > 10_000
    assert (out / '.gitignore').read_text().splitlines()[1:] == ['bags/', 'logs/']
    bag = bags.read_bag(out / est['bag'], require=(topics.WRIST, topics.REFERENCE))
    assert bag.metadata['run']['name'] == 'estimated_offset_2N'
    ref = bag.series[topics.REFERENCE].values[:, 2]
    assert ref.max() == cfg.force_command_n - 0.5 and ref.min() == 0.0
    with np.load(str(out / est['bag']) + '.npz') as z:
        assert z['position'].shape == (ref.size, 3)
    assert any('estimated_offset_2N: contact-force RMSE 0.500 N' in m for m in said)
    assert not list(out.rglob('.*tmp*'))
