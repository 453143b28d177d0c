"""scripts/compare_checkpoints.py: the retrain comparison table from peers and single-view runs."""
import importlib.util
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location('compare_checkpoints', REPO / 'scripts' / 'compare_checkpoints.py')
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def _runs(root: Path, name: str, sims, pen_sv: float):
    (root / f'peers_{name}').mkdir(parents=True)
    recs = []
    for i, s in enumerate(sims):
        for row in ('Init', 'GE-opt'):
            recs.append({'row': row, 'cell': [0, i % 2], 'pen_pct': 100.0 * (i == 0), 'pen_5mm_pct': 0.0,
                         'max_pen_mm': 1.0, 'vcon_pct': 10.0, 'r_dist_mm': 5.0, 'angle_deg': 4.0,
                         'iv_grasptta_cm3': 2.0, 'sim_displacement_cm': s if row == 'GE-opt' else s + 1.0,
                         'div_mm': 10.0 + i % 2})
    (root / f'peers_{name}' / 'records.jsonl').write_text('\n'.join(json.dumps(r) for r in recs) + '\n')
    (root / f'sv_{name}').mkdir()
    stat = lambda v: {'mean': v}                                                 # noqa: E731
    cond = {'GE-opt': {'pen_pct': stat(pen_sv), 'pen_5mm_pct': stat(20.0), 'fcon_pct': stat(97.0),
                       'r_dist_mm': stat(25.0)}, 'best_max_pen_mm': {'max': 11.0, 'deeper_than_5mm_pct': 2.5}}
    (root / f'sv_{name}' / 'single_view.json').write_text(json.dumps(
        {'checkpoints': {'ours': {'path': f'/ckpt/{name}'}}, 'summary': {'conditions': {'single view': cond}}}))


def test_the_table_and_json_follow_the_runs(tmp_path, capsys):
    m = _load()
    _runs(tmp_path, 'a', [0.5, 1.5, 7.0, 0.0], 8.0)
    _runs(tmp_path, 'b', [2.0, 2.0, 2.0, 2.0], 13.0)
    out = tmp_path / 'cmp.json'
    assert m.main(['--runs', str(tmp_path), '--names', 'a', 'b', '--json', str(out), '--markdown']) == 0
    fig = json.loads(out.read_text())
    ge = fig['a']['peers']['GE-opt']
    assert ge['sim_mean_cm'] == 2.25 and ge['sim_median_cm'] == 1.0 and ge['sim_drop_5cm_pct'] == 25.0
    assert ge['pen_pct'] == 25.0 and ge['div_mm'] == 10.5 and fig['a']['checkpoint'] == '/ckpt/a'
    assert fig['a']['peers']['Init']['sim_mean_cm'] == 3.25
    assert fig['b']['single_view']['single view']['pen_pct'] == 13.0
    table = capsys.readouterr().out
    assert '| a | GE-opt | 25.0 |' in table and '8.0 / 20.0, 97.0, 25.0, 11.0' in table
    assert m.main(['--runs', str(tmp_path), '--names', 'c']) == 2                  # missing runs
