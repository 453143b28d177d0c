"""The robot-hand benchmark's summary and its BENCHMARKS.md region, on hand-made records with
known answers (the protocol itself runs in scripts/bench_robot_hands.py)."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from dcgrasp_ros.core.evaluation.robot_hands import RobotHandsConfig, robot_hands_markdown, summarise

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'bench_robot_hands.py'


def _rows():
    rows, timing = [], []
    for mode, depths, tips, sim in (('plain', [0.004, 0.012, 0.020, 0.0], [1, 2, 2, 3], [5.0, 1.0, 3.0, 3.0]),
                                    ('refined', [0.001, 0.002, 0.003, 0.002], [3, 4, 3, 4], [1.0, 2.0, 2.0, 3.0])):
        for g, (d, t, s) in enumerate(zip(depths, tips, sim)):
            rows.append({'hand': 'allegro_right', 'mode': mode, 'object': 'mug', 'request': 0,
                         'grasp': g, 'depth_m': d, 'fingertips_within_5mm': t, 'fingertips': 4,
                         'fingertip_error_m': 0.01, 'sim_displacement_cm': s, 'sim_failed': False})
        for solve_s in (0.1, 0.2, 0.4):
            timing.append({'hand': 'allegro_right', 'mode': mode, 'solve_s': solve_s,
                           'stage_s': solve_s + 0.01, 'load_average': 2.0})
    return rows, timing


def test_summary_has_the_known_answers():
    s = summarise(*_rows())
    plain, ref = s['allegro_right/plain'], s['allegro_right/refined']
    assert plain['pen_1cm_pct'] == pytest.approx(50.0) and ref['pen_1cm_pct'] == 0.0
    assert plain['mean_max_depth_mm'] == pytest.approx(9.0) and ref['mean_max_depth_mm'] == pytest.approx(2.0)
    assert plain['fingertips_within_5mm'] == pytest.approx(2.0) and ref['fingertips_within_5mm'] == 3.5
    assert ref['sim_displacement_cm'] == pytest.approx(2.0) and ref['time_per_8_ms'] == pytest.approx(200.0)
    assert ref['fingertip_error_mm'] == pytest.approx(10.0) and ref['grasps'] == 4


def test_region_and_report_only(tmp_path):
    rows, timing = _rows()
    result = {'config': {'objects': ['mug'], 'scale': 1.0, 'requests_per_object': 1,
                         'samples_per_request': 4}, 'summary': summarise(rows, timing),
              'total_s': 60.0, 'created': 'today', 'git': 'abc', 'command_line': 'python x.py'}
    text = robot_hands_markdown(result, 'python x.py', 'docs/benchmark/robot_gallery.png')
    assert '| allegro_right refined | 4 | 0.0 | 2.00 | 3.50 of 4 |' in text
    assert 'Pen 1 cm: 0.00 % (target <= 10): **met**' in text
    assert 'per 8 grasps: 200.00 ms (target <= 300): **met**' in text
    assert '![robot-hand gallery](docs/benchmark/robot_gallery.png)' in text
    md = tmp_path / 'BENCHMARKS.md'
    md.write_text('# Benchmarks\n\n<!-- BEGIN GENERATED: other -->\nkeep me\n<!-- END GENERATED: other -->\n')
    js = tmp_path / 'r.json'
    js.write_text(json.dumps(result))
    spec = importlib.util.spec_from_file_location('bench_robot_hands', SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(['--report-only', str(js), '--update-benchmarks-md', str(md)]) == 0
    out = md.read_text()
    assert 'keep me' in out and '<!-- BEGIN GENERATED: robot-hands -->' in out
    assert '| allegro_right plain | 4 | 50.0 | 9.00 | 2.00 of 4 |' in out


def test_config_refuses_unknown_objects():
    with pytest.raises(ValueError, match='objects'):
        RobotHandsConfig(objects=('teapot',))
    with pytest.raises(ValueError, match='requests_per_object'):
        RobotHandsConfig(requests_per_object=0)


def _record(hands, objects=('mug',), command='python x.py', total_s=60.0, gallery='g.png'):
    rows, timing = _rows()
    rows = [dict(r, hand=h) for h in hands for r in rows]
    timing = [dict(t, hand=h) for h in hands for t in timing]
    return {'config': {'hands': list(hands), 'objects': list(objects), 'scale': 1.0,
                       'requests_per_object': 1, 'samples_per_request': 4, 'num_points': 2048,
                       'seed': 0, 'simulate': True},
            'grasps': rows, 'timing': timing, 'summary': summarise(rows, timing),
            'total_s': total_s, 'created': 'today', 'git': 'abc', 'command_line': command,
            'gallery': gallery}


def test_merged_records_keep_the_old_hands_and_list_both_runs():
    from dcgrasp_ros.core.evaluation.robot_hands import merge_records
    old = _record(['allegro_right', 'fourier_right'], command='python old.py', total_s=600.0)
    new = _record(['allegro_left', 'fourier_right'], command='python new.py', total_s=120.0,
                  gallery='left.png')
    new['grasps'] = [dict(r, depth_m=0.0) for r in new['grasps']]
    new['config']['objects'] = tuple(new['config']['objects'])     # as a fresh run has it
    m = merge_records(old, new)
    assert m['config']['hands'] == ['allegro_right', 'allegro_left', 'fourier_right']
    assert m['summary']['fourier_right/plain']['mean_max_depth_mm'] == 0.0     # re-measured
    assert m['summary']['allegro_right/plain']['mean_max_depth_mm'] == pytest.approx(9.0)
    assert [r['hands'] for r in m['runs']] == [['allegro_right'], ['allegro_left', 'fourier_right']]
    assert m['total_s'] == pytest.approx(720.0)
    text = robot_hands_markdown(m, 'unused', ['g.png', 'left.png'])
    assert 'Merged from `python old.py`' in text and '`python new.py`' in text
    assert '| allegro_left plain | 4 | 0.0 | 0.00 |' in text
    assert '![robot-hand gallery](g.png)' in text and '![robot-hand gallery](left.png)' in text
    with pytest.raises(ValueError, match="different \\['objects'\\]"):
        merge_records(old, _record(['allegro_left'], objects=('apple',)))


def test_left_requests_mirror_the_direction():
    from dcgrasp_ros.core.evaluation.robot_hands import left_request
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    req = GraspRequest(direction=(0.3, -0.2, -1.0), root_distance=0.08, num_samples=8, seed=5)
    left = left_request(req)
    want = np.asarray(req.direction) * [-1.0, 1.0, 1.0]                  # x negated, unit
    assert left.hand_side == 'left' and np.allclose(left.direction, want)
    assert np.allclose(np.linalg.norm(left.direction), 1.0)
    assert (left.root_distance, left.num_samples, left.seed) == (0.08, 8, 5)
    assert left_request(GraspRequest(seed=1)).direction is None
