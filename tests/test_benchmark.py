"""`dcgrasp benchmark --quick` on a tiny model: the JSON and the generated tables are complete
and consistent (every table, row and column, std present, numbers finite, paper rows beside
ours), and BENCHMARKS.md regions written by others survive regeneration."""
from dataclasses import replace
import json
import re
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.evaluation import markdown, plan, records, report
from dcgrasp_ros.core.evaluation.benchmark import BenchmarkRunner



def _tiny_checkpoint(path: Path, *, predict_profile: bool) -> Path:
    """A randomly initialised, tiny denoiser saved through the checkpoint API."""
    from dcgrasp_ros.core.diffusion.checkpoint import save_checkpoint
    from dcgrasp_ros.core.hand.model import load_hand_model
    from dcgrasp_ros.core.diffusion.model import Denoiser, DenoiserConfig
    from dcgrasp_ros.core.diffusion.schedule import ScheduleConfig
    from dcgrasp_ros.core.geometry import farthest_point_indices

    hand = load_hand_model(None)
    rest = hand.rest_vertices(torch.zeros(1, 10))[0].numpy()
    ids = sorted(int(i) for i in farthest_point_indices(rest, 32, start=0))
    cfg = DenoiserConfig(width=16, depth=1, heads=2, mlp_ratio=2.0, profile_size=hand.num_profile_vertices,
                         bps_hidden=16, shape_hidden=16, num_rest_vertices=len(ids), rest_vertex_ids=tuple(ids),
                         predict_profile=predict_profile)
    gen = torch.Generator().manual_seed(0)
    model = Denoiser(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.02 * torch.randn(p.shape, generator=gen))
    X = cfg.x_dim
    mean, std = torch.zeros(X), torch.full((X,), 0.05)
    sl = cfg.slices
    if predict_profile:
        mean[sl['distance_profile']], std[sl['distance_profile']] = 0.02, 0.02
    rot = sl['rot6d']
    if True:   # identity rotations on average
        mean[rot] = torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]).repeat((rot.stop - rot.start) // 6)
        std[rot] = 0.2
    save_checkpoint(path, model, schedule_config=ScheduleConfig(num_train_timesteps=50),
                    target_mean=mean, target_std=std, hand_model_id=hand.hand_id,
                    bps_params={'radius': 0.15, 'seed': 0, 'num_points': cfg.bps_size},
                    training_data_version='test-tiny', git_rev='test')
    return path


def _model_api_available() -> bool:
    try:
        import dcgrasp_ros.core.diffusion.sampler  # noqa: F401
        import dcgrasp_ros.core.training  # noqa: F401
        return True
    except ImportError:
        return False


def _tiny_config() -> plan.BenchmarkConfig:
    """Every table and column, at the smallest size: 2 grasps a cell, 2 refinement steps."""
    cfg = plan.quick_config()
    keep = ('default', 'no L_col')
    return replace(cfg, samples_per_cell=2, samples_per_request=2, study_samples=2, ablation_samples=2,
                   scales_training_like=(0.8, 1.2), scales_unseen=(0.8, 1.2), study_objects=('apple',),
                   ablation=tuple(v for v in cfg.ablation if v.name in keep), ablation_objects=('apple',),
                   root_distances_m=(0.05, 0.08, 0.11), refinement_iterations=2, num_points=512,
                   pipeline_overrides=(('ddim_steps', 2), ('dp_guidance', False)), simulation=False,
                   speed=plan.SpeedConfig(num_samples=(1, 2), cloud_sizes=(1_000, 4_000), ddim_steps=(2, 4),
                                        repeats=1, repeats_large=1, reference_samples=2))


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('bench')
    ours = base = 'none'     # never pick up shipped weights in this test
    if _model_api_available():
        ours = str(_tiny_checkpoint(tmp / 'tiny', predict_profile=True))
        base = str(_tiny_checkpoint(tmp / 'tiny_base', predict_profile=False))
        from dcgrasp_ros.core.pipeline.grasp_pipeline import GraspPipeline, PipelineConfig
        try:
            GraspPipeline(PipelineConfig(checkpoint=ours, max_points=256))
        except NotImplementedError:   # the pipeline cannot sample yet: the refinement-only path
            ours = base = 'none'
    runner = BenchmarkRunner(_tiny_config(), checkpoint=ours, baseline_checkpoint=base,
                                out_dir=tmp / 'out', progress=False, log=lambda *_: None,
                                command_line='pytest tests/test_benchmark.py')
    result = runner.run()
    md = tmp / 'BENCHMARKS.md'
    md.write_text('# Benchmarks\n\n## Refinement timings\n\nhand-written, must survive\n\n'
                  '<!-- BEGIN GENERATED: quality -->\nstale\n<!-- END GENERATED: quality -->\n\n'
                  '## Node latency\n\nkept too\n')
    rep = report.generate_report(tmp / 'out' / 'benchmark.json', benchmarks_md=md, figures_dir=tmp / 'fig')
    return {'result': result, 'json': json.loads((tmp / 'out' / 'benchmark.json').read_text()),
            'md': md.read_text(), 'report': rep, 'tmp': tmp, 'with_model': ours != 'none'}


def _finite_summary(summary, keys, where):
    for k in keys:
        assert k in summary, f'{where}: column {k} missing'
        cell = summary[k]
        assert set(cell) >= {'mean', 'std', 'n'}, f'{where}/{k}: {cell}'
        if cell['n']:
            assert math.isfinite(cell['mean']) and math.isfinite(cell['std']), f'{where}/{k}: {cell}'
            assert cell['std'] >= 0


def test_json_has_provenance(run):
    js = run['json']
    assert js['schema'] == records.SCHEMA
    assert js['created'] and js['config']['preset'] == 'quick'
    assert 'revision' in js['git']
    assert js['machine']['cpu_model'] and js['machine']['logical_cpus']
    if run['with_model']:
        assert len(js['checkpoints']['ours']['sha256']) == 64
        assert len(js['checkpoints']['baseline']['sha256']) == 64
    assert js['errors'] == [], js['errors'][:1]
    assert isinstance(js['timing']['total_s'], float) and 'phases_s' in js['timing']


def test_tables_complete_and_finite(run):
    cfg = _tiny_config()
    t = run['json']['quality']['tables']
    main = records.MAIN_METRIC_KEYS
    all_keys = [m.key for m in records.METRICS]
    rows = records.ROWS if run['with_model'] else ('Init', 'GE-opt')
    for group, objs in (('training_like', cfg.training_like), ('unseen', cfg.unseen)):
        scales = cfg.scales_training_like if group == 'training_like' else cfg.scales_unseen
        labels = ['All'] + [records.scale_label(s) for s in scales]
        assert list(t['table1'][group]) == labels
        for label in labels:
            for row in rows:
                s = t['table1'][group][label][row]
                _finite_summary(s, all_keys, f'table1/{group}/{label}/{row}')
                for k in main:
                    assert s[k]['n'] > 0, f'table1/{group}/{label}/{row}/{k} empty'
    for obj in cfg.objects:
        for row in rows:
            _finite_summary(t['table2'][obj][row], main, f'table2/{obj}/{row}')
            assert t['table2'][obj][row]['pen_pct']['n'] == len(cfg.scales_unseen) * cfg.samples_per_cell
    assert list(t['table3']) == ['5cm', '8cm', '11cm']
    for label, rr in t['table3'].items():
        for row in ('Init', 'GE-opt'):
            _finite_summary(rr[row], main, f'table3/{label}/{row}')
            assert rr[row]['r_dist_mm']['n'] == len(cfg.study_object_list()) * cfg.study_samples
    assert list(t['table4']) == ['Normal', 'Uniform[-3,3]']
    for label, rr in t['table4'].items():
        _finite_summary(rr['GE-opt'], main, f'table4/{label}')
    assert 'default' in t['ablation'] and len(t['ablation']) >= 2
    for name, rr in t['ablation'].items():
        _finite_summary(rr['GE-opt'], main, f'ablation/{name}')


def test_share_metrics_are_percentages_and_consistent(run):
    t = run['json']['quality']['tables']
    for group in t['table1'].values():
        for rows in group.values():
            for s in rows.values():
                for k in ('pen_pct', 'fcon_pct', 'pen_5mm_pct', 'pen_2mm_pct', 'fcon_5mm_pct', 'fcon_2mm_pct'):
                    if s[k]['n']:
                        assert 0.0 <= s[k]['mean'] <= 100.0
                # stricter thresholds can only flag more penetration, less contact
                if s['pen_pct']['n']:
                    assert s['pen_pct']['mean'] <= s['pen_5mm_pct']['mean'] + 1e-9 <= s['pen_2mm_pct']['mean'] + 2e-9
                    assert s['fcon_2mm_pct']['mean'] <= s['fcon_5mm_pct']['mean'] + 1e-9 <= s['fcon_pct']['mean'] + 2e-9
    # 'All' pools the per-scale cells
    tl = t['table1']['unseen']
    n_all = tl['All']['GE-opt']['pen_pct']['n']
    assert n_all == sum(v['GE-opt']['pen_pct']['n'] for k, v in tl.items() if k != 'All')


def test_speed_section(run):
    sp = run['json']['speed']
    assert [e['num_samples'] for e in sp['num_samples']] == [1, 2]
    for e in sp['num_samples'] + sp['cloud_size']:
        assert 'error' not in e, e
        for k in ('total_s', 'preprocess_s', 'sampling_s', 'refinement_s'):
            assert e[k]['median'] is not None and e[k]['median'] >= 0
        assert e['memory']['peak_rss_mib'] > 0
    if run['with_model']:
        assert [e['ddim_steps'] for e in sp['ddim_steps']] == [2, 4]
    assert sp['machine']['cpu_model']


def test_markdown_regions_and_paper_rows(run):
    md = run['md']
    assert 'hand-written, must survive' in md and 'kept too' in md and 'stale' not in md
    for name in ('quality', 'speed'):
        assert md.count(f'<!-- BEGIN GENERATED: {name} -->') == 1
        assert md.count(f'<!-- END GENERATED: {name} -->') == 1
    assert '| All | Ours (GE-opt) | ours |' in md and '| All | Ours (GE-opt) | paper |' in md
    assert '| 120% | Baseline | paper | 65.10 (45.03)' in md      # Table 1, GraspShape, 120 %
    assert '| apple | Ours (GE-opt) | paper | 0.00 (0.00)' in md   # Table 2
    assert '| 8cm | Ours (GE-opt) | paper | 0.52 (4.13)' in md     # Table 3
    assert '| Uniform[-3,3] | Ours (GE-opt) | paper |' in md       # Table 4
    assert 'Where we are ahead of the paper and where behind' in md
    assert 'ahead in' in md and 'behind in' in md
    # running again replaces, never duplicates
    report.generate_report(run['tmp'] / 'out' / 'benchmark.json', benchmarks_md=run['tmp'] / 'BENCHMARKS.md',
                           figures_dir=run['tmp'] / 'fig')
    again = (run['tmp'] / 'BENCHMARKS.md').read_text()
    assert again.count('<!-- BEGIN GENERATED: quality -->') == 1 and 'kept too' in again


def test_figures_written(run):
    figs = run['report']['figures']
    assert any('scale' in k for k in figs) and any('root distance' in k for k in figs)
    for path in figs.values():
        assert Path(path).is_file() and Path(path).stat().st_size > 1000
    assert any('Gallery' in k for k in figs), run['json']['notes']


def test_controls_follow_the_protocol():
    rng = np.random.default_rng(0)
    c = plan.sample_controls(2000, plan.ControlSampling(), rng)
    d = np.stack([x.direction for x in c])
    r = np.array([x.root_distance for x in c])
    b = np.stack([x.shape for x in c])
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.all(np.abs(d.mean(0)) < 0.08)                 # uniform on the sphere
    assert r.min() >= 0.04 and r.max() <= 0.12 and abs(np.median(r) - 0.08) < 0.003
    assert abs(b.std() - 1.0) < 0.05
    u = plan.sample_controls(500, plan.ControlSampling(shape='uniform'), rng)
    ub = np.stack([x.shape for x in u])
    assert ub.min() >= -3.0 and ub.max() <= 3.0 and ub.std() > 1.5
    # streams are named, not ordered: a cell's controls do not depend on other cells
    a1 = plan.sample_controls(3, plan.ControlSampling(), plan.rng_for(0, 'controls', 'mug'))
    a2 = plan.sample_controls(3, plan.ControlSampling(), plan.rng_for(0, 'controls', 'mug'))
    assert all(np.array_equal(x.direction, y.direction) for x, y in zip(a1, a2))


def test_summary_std_rules():
    recs = []
    for cell, pens in ((('a',), [100.0, 0.0]), (('b',), [0.0, 0.0])):
        for i, p in enumerate(pens):
            recs.append({'cell': cell, 'request': i, 'pen_pct': p, 'r_dist_mm': 2.0 * i})
    s = records.summarize_records(recs, ('pen_pct', 'r_dist_mm'))
    assert s['pen_pct']['mean'] == pytest.approx(25.0)
    assert s['pen_pct']['std'] == pytest.approx(25.0)       # std over the cells' shares (50, 0)
    assert s['r_dist_mm']['std'] == pytest.approx(1.0)      # std over grasps


def test_report_region_replacement_keeps_other_text():
    text = 'a\n<!-- BEGIN GENERATED: quality -->\nold\n<!-- END GENERATED: quality -->\nb\n'
    out = markdown.replace_region(text, 'quality', 'new')
    assert out == 'a\n<!-- BEGIN GENERATED: quality -->\nnew\n<!-- END GENERATED: quality -->\nb\n'
    out2 = markdown.replace_region(out, 'speed', 'fast')
    assert out2.startswith(out) and '<!-- BEGIN GENERATED: speed -->\nfast\n' in out2


def _model_card_metrics():
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        'model_card_metrics', Path(__file__).parents[1] / 'scripts' / 'model_card_metrics.py')
    mcm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mcm)
    return mcm


def test_model_card_metrics_script_writes_measured_rows(tmp_path):
    """scripts/model_card_metrics.py copies Table 1 'All' rows of a benchmark result into the
    model card's and README's tables (numbers never typed by hand)."""
    mcm = _model_card_metrics()
    cell = lambda m: {'mean': m, 'std': 1.0, 'n': 4}  # noqa: E731
    rows = {stage: {k: cell(v) for k, v in (('pen_pct', p), ('fcon_pct', 100.0),
                                            ('r_dist_mm', 7.25), ('angle_deg', 4.5))}
            for stage, p in (('Init', 40.0), ('GE-opt', 3.125))}
    result = {'git': {'revision': 'abcdef0123'}, 'created': '2026-12-15T00:00:00',
              'command_line': 'dcgrasp benchmark --out x', 'sizing': {'samples_per_cell': 16},
              'machine': {'logical_cpus': 2, 'device': 'cpu'},
              'quality': {'tables': {'table1': {'training_like': {'All': rows},
                                                'unseen': {'All': rows}}}}}
    card = tmp_path / 'card.md'
    card.write_text('# card\n<!-- BEGIN GENERATED: model-metrics -->\nold\n'
                    '<!-- END GENERATED: model-metrics -->\ntail\n')
    markdown.update_benchmarks_md(card, {'model-metrics': mcm.model_card_text(result)})
    text = card.read_text()
    assert 'old' not in text and text.endswith('tail\n') and '**16 samples' in text
    assert '| mug, can, smartphone | GE-opt (refined) | 3.12 |' in text
    assert 'git abcdef0' in text
    assert '40.0 % → 3.1 %' in mcm.readme_text(result, {})


def test_readme_and_model_card_numbers_are_generated(tmp_path):
    """Every generated region of README.md and MODEL_CARD.md equals what the generator writes
    from the committed docs/benchmark/summary.json, so a hand edit of a number fails here."""
    mcm = _model_card_metrics()
    repo = Path(__file__).parents[1]
    summary = repo / 'docs' / 'benchmark' / 'summary.json'
    files = ['--model-card', str(repo / 'MODEL_CARD.md'), '--readme', str(repo / 'README.md')]
    assert mcm.main([str(summary), '--check', *files]) == 0
    expected = mcm.expected_regions(json.loads(summary.read_text()), mcm.load_paper_tables())
    for path, key in ((repo / 'MODEL_CARD.md', 'model_card'), (repo / 'README.md', 'readme')):
        text = path.read_text()
        for name in expected[key]:
            assert mcm.region_body(text, name) is not None, f'{path.name}: region {name} missing'
    # a number typed by hand is caught
    edited = tmp_path / 'README.md'
    readme = (repo / 'README.md').read_text()
    typed = re.search(r'(\d+) / (\d+) ms', mcm.region_body(readme, 'benchmark-speed'))
    assert typed is not None
    edited.write_text(readme.replace(typed.group(0),
                                     f'{int(typed.group(1)) + 40} / {typed.group(2)} ms'))
    assert mcm.main([str(summary), '--check', '--readme', str(edited)]) == 1


def test_the_benchmark_command_sets_pipeline_fields():
    """``dcgrasp benchmark --set FIELD=VALUE``: into the run's pipeline overrides (and so into
    every pipeline's PipelineConfig), also with --single-view; an unknown field is refused."""
    import argparse
    from dcgrasp_ros.commands import benchmark as cmd
    from dcgrasp_ros.core.evaluation.pipelines import make_pipeline_config
    sub = argparse.ArgumentParser().add_subparsers()
    parser = cmd.add_parser(sub)
    args = parser.parse_args(['--quick', '--set', 'candidate_pool_scope=all', '--set',
                              'candidate_pool_rank=wrench'])
    cfg = cmd._config(args)
    assert ('candidate_pool_scope', 'all') in cfg.pipeline_overrides
    pipe = make_pipeline_config(None, 'cpu', cfg)
    assert (pipe.candidate_pool_scope, pipe.candidate_pool_rank) == ('all', 'wrench')
    with pytest.raises(ValueError, match='--set'):
        cmd._config(parser.parse_args(['--quick', '--set', 'no_such_field=1']))
    sv = cmd._single_view_config(parser.parse_args(['--single-view', '--set', 'candidate_pool=3', '--set',
                                                    'refinement.w_dir=0']))
    pipe = make_pipeline_config(None, 'cpu', sv.bench_config())
    assert (pipe.candidate_pool, pipe.refinement.w_dir) == (3, 0.0)
    with pytest.raises(ValueError, match='--set'):
        cmd._single_view_config(parser.parse_args(['--single-view', '--set', 'no_such_field=1']))
