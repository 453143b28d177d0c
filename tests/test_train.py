"""Training: overfitting a handful of samples, exact resume, object-level validation split,
checkpoint output usable by the sampler, and a two-process DDP (gloo) smoke run."""
import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import torch

from dcgrasp_ros.core.diffusion.checkpoint import load_checkpoint
from dcgrasp_ros.core.training import (ShardedBatches, TrainConfig, preset_config, prepare_arrays,
                                      split_by_object, synthetic_corpus, train)

REPO = Path(__file__).resolve().parents[1]


def _log(out):
    return [json.loads(l) for l in (Path(out) / 'log.jsonl').read_text().splitlines()]


def test_tiny_model_overfits_a_handful_of_samples(tmp_path):
    corpus = synthetic_corpus(8, num_objects=4, seed=0)
    cfg = preset_config('tiny', steps=200, batch_size=8, lr=3e-3, warmup_steps=20, weight_decay=0.0,
                        p_drop_shape=0.0, p_drop_pose=0.0, val_fraction=0.0, log_every=25,
                        checkpoint_every=10_000)
    res = train(cfg, corpus, tmp_path / 'run', resume=False, progress=False)
    losses = [r['loss'] for r in _log(tmp_path / 'run') if 'loss' in r]
    assert losses[0] > 10 * losses[-1], losses
    assert res.steps == 200 and (tmp_path / 'run' / 'final' / 'model.safetensors').is_file()


def test_training_is_deterministic_from_the_seed(tmp_path):
    corpus = synthetic_corpus(24, num_objects=6, seed=1)
    cfg = preset_config('tiny', steps=4, batch_size=8, log_every=2, checkpoint_every=3, val_fraction=0.2,
                        warmup_steps=2)
    train(cfg, corpus, tmp_path / 'a', resume=False, progress=False)
    train(cfg, corpus, tmp_path / 'b', resume=False, progress=False)
    a = load_checkpoint(tmp_path / 'a' / 'final').model.state_dict()
    b = load_checkpoint(tmp_path / 'b' / 'final').model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    state = torch.load(tmp_path / 'a' / 'training_state.pt', weights_only=False)
    assert state['step'] == 4 and set(state) >= {'optimizer', 'ema', 'model', 'torch_rng_state'}
    assert any('val_loss' in r for r in _log(tmp_path / 'a'))


def test_exact_resume_after_interruption(tmp_path):
    corpus = synthetic_corpus(24, num_objects=6, seed=1)
    cfg = preset_config('tiny', steps=6, batch_size=8, log_every=2, checkpoint_every=3, val_fraction=0.2,
                        warmup_steps=2)
    train(cfg, corpus, tmp_path / 'full', resume=False, progress=False)

    class Stop(Exception):
        pass
    import dcgrasp_ros.core.training.trainer as tr
    orig = tr.save_checkpoint

    def interrupt(path, *a, **k):            # crash right after the step-3 checkpoint is written
        orig(path, *a, **k)
        raise Stop
    tr.save_checkpoint = interrupt
    try:
        with pytest.raises(Stop):
            train(cfg, corpus, tmp_path / 'cut', resume=False, progress=False)
    finally:
        tr.save_checkpoint = orig
    assert torch.load(tmp_path / 'cut' / 'training_state.pt', weights_only=False)['step'] == 3
    train(cfg, corpus, tmp_path / 'cut', resume=True, progress=False)
    a = load_checkpoint(tmp_path / 'full' / 'final').model.state_dict()
    b = load_checkpoint(tmp_path / 'cut' / 'final').model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_time_budget_stops_early_and_saves(tmp_path):
    corpus = synthetic_corpus(16, num_objects=4, seed=0)
    cfg = preset_config('tiny', steps=100_000, batch_size=8, log_every=1000, checkpoint_every=100_000,
                        val_fraction=0.25, time_budget_s=0.5)
    res = train(cfg, corpus, tmp_path / 'run', resume=False, progress=False)
    assert 0 < res.steps < 100_000
    ck = load_checkpoint(tmp_path / 'run' / 'final')
    assert ck.training_summary['stopped_by_time_budget'] and ck.training_summary['steps'] == res.steps
    assert any(r.get('event') == 'time_budget' for r in _log(tmp_path / 'run'))


def test_validation_split_holds_out_whole_objects():
    corpus = synthetic_corpus(40, num_objects=10, seed=2)
    arrays, cfg = prepare_arrays(corpus, preset_config('tiny').model)
    tr, va = split_by_object(arrays.object_id, 0.2, seed=0)
    assert len(va) > 0 and len(tr) + len(va) == 40
    assert not set(arrays.object_id[tr].tolist()) & set(arrays.object_id[va].tolist())
    assert cfg.profile_size == 12 and cfg.num_rest_vertices == 16 and len(cfg.rest_vertex_ids) == 16


def test_sharded_batches_partition_each_epoch():
    idx = torch.arange(100, 120)
    a, b = ShardedBatches(idx, 5, 0, 2, seed=3), ShardedBatches(idx, 5, 1, 2, seed=3)
    ep_a = torch.cat([a(0), a(1)])
    ep_b = torch.cat([b(0), b(1)])
    assert sorted(torch.cat([ep_a, ep_b]).tolist()) == list(range(100, 120))   # disjoint, complete
    assert torch.equal(a(1), ShardedBatches(idx, 5, 0, 2, seed=3)(1))          # pure function of step


def test_bad_config_and_corpus():
    with pytest.raises(ValueError, match='steps'):
        TrainConfig(steps=0)
    with pytest.raises(ValueError, match='preset'):
        preset_config('huge')
    corpus = synthetic_corpus(8)
    corpus.direction = corpus.direction[:4]
    with pytest.raises(ValueError, match='direction'):
        prepare_arrays(corpus, preset_config('tiny').model)

    with pytest.raises(ValueError, match='view_share'):
        TrainConfig(view_share=1.5)


def _corpus_with_views(n=24, objects=6, views=3, seed=0):
    """A synthetic corpus (dict) with per-object single-view codes and centres; the last view
    of object 0 is invalid."""
    from dataclasses import asdict
    c = asdict(synthetic_corpus(n, num_objects=objects, seed=seed))
    rng = np.random.default_rng(seed)
    c['object_view_bps'] = rng.uniform(0.0, 0.1, (objects, views, c['bps'].shape[1])).astype(np.float32)
    c['object_view_centre'] = rng.uniform(-0.02, 0.02, (objects, views, 3)).astype(np.float32)
    valid = np.ones((objects, views), bool)
    valid[0, -1] = False
    c['object_view_valid'] = valid
    return c


def test_view_rows_shift_the_translation_to_the_view_centre():
    from dcgrasp_ros.core.training.arrays import compute_normalization, gather_batch, view_choice
    c = _corpus_with_views()
    arrays, cfg = prepare_arrays(c, preset_config('tiny').model)
    M = c['bps'].shape[0]
    assert arrays.num_views == 3 and arrays.bps.shape[0] == M + M * 3
    assert int(arrays.view_rows[0, 2]) == 0                      # invalid view -> the full cloud
    idx = torch.arange(len(arrays.direction))
    norm = compute_normalization(arrays, idx)
    assert view_choice(arrays, idx, 0.0, torch.Generator().manual_seed(0)) is None
    rows = view_choice(arrays, idx, 1.0, torch.Generator().manual_seed(0))
    obj = arrays.bps_index[idx]
    assert all(int(r) in arrays.view_rows[o].tolist() for r, o in zip(rows, obj))
    x_full, bps_full, *_ = gather_batch(arrays, idx, norm)
    x_view, bps_view, *_ = gather_batch(arrays, idx, norm, rows)
    col = arrays.translation_col
    sl = slice(col, col + 3)
    std = norm.target_std[sl]
    shift = (x_full[:, sl] - x_view[:, sl]) * std                     # metres
    torch.testing.assert_close(shift, arrays.bps_offset[rows], atol=1e-5, rtol=0)
    torch.testing.assert_close(x_full[:, :col], x_view[:, :col])      # the profile is unchanged
    torch.testing.assert_close(bps_view, arrays.bps[rows])
    half = view_choice(arrays, idx.repeat(50), 0.5, torch.Generator().manual_seed(1))
    assert 0.35 < float((half >= M).float().mean()) < 0.6


def test_training_with_views_reports_view_validation(tmp_path):
    c = _corpus_with_views(32, objects=8)
    cfg = preset_config('tiny', steps=4, batch_size=8, log_every=2, checkpoint_every=2, val_fraction=0.25,
                        warmup_steps=2, view_share=0.5)
    train(cfg, c, tmp_path / 'a', resume=False, progress=False)
    train(cfg, c, tmp_path / 'b', resume=False, progress=False)
    vals = [r for r in _log(tmp_path / 'a') if 'val_view_loss' in r]
    assert vals and all(np.isfinite(r['val_view_loss']) and np.isfinite(r['val_loss']) for r in vals)
    a = load_checkpoint(tmp_path / 'a' / 'final').model.state_dict()
    b = load_checkpoint(tmp_path / 'b' / 'final').model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)                    # the view choice is seeded
    plain = preset_config('tiny', steps=4, batch_size=8, log_every=2, checkpoint_every=2, val_fraction=0.25,
                          warmup_steps=2)
    train(plain, c, tmp_path / 'c', resume=False, progress=False)
    d = load_checkpoint(tmp_path / 'c' / 'final').model.state_dict()
    assert not all(torch.equal(a[k], d[k]) for k in a)                # the views were read


DDP_SCRIPT = '''
import json, os, sys
from dcgrasp_ros.core.training import preset_config, synthetic_corpus, train
out = sys.argv[1]
cfg = preset_config('tiny', steps=4, batch_size=8, log_every=2, checkpoint_every=2, val_fraction=0.25,
                    device='cpu', num_threads=1, time_budget_s=600.0)  # exercises the budget broadcast
res = train(cfg, synthetic_corpus(32, num_objects=8, seed=0), out, resume=False, progress=False)
rank = int(os.environ['RANK'])
with open(os.path.join(out, f'rank{rank}.json'), 'w') as f:
    json.dump({'world_size': res.world_size, 'steps': res.steps, 'train_loss': res.train_loss}, f)
'''


def test_ddp_two_process_gloo_smoke(tmp_path):
    script = tmp_path / 'ddp_smoke.py'
    script.write_text(DDP_SCRIPT)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''),
               OMP_NUM_THREADS='1')
    proc = subprocess.run([sys.executable, '-m', 'torch.distributed.run', '--nproc_per_node=2', '--standalone',
                           str(script), str(tmp_path / 'out')], env=env, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    r0 = json.loads((tmp_path / 'out' / 'rank0.json').read_text())
    r1 = json.loads((tmp_path / 'out' / 'rank1.json').read_text())
    assert r0['world_size'] == r1['world_size'] == 2 and r0['steps'] == 4
    assert r0['train_loss'] == pytest.approx(r1['train_loss'])   # all-reduced loss
    log = [json.loads(l) for l in (tmp_path / 'out' / 'log.jsonl').read_text().splitlines()]
    assert log[0]['world_size'] == 2 and any('val_loss' in r for r in log)
    ck = load_checkpoint(tmp_path / 'out' / 'final')
    assert ck.training_summary['world_size'] == 2


# ------------------------------------------------------------------------------------------
# The sampler on a freshly trained tiny checkpoint
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope='module')
def tiny_checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp('sampler_run')
    corpus = synthetic_corpus(32, num_objects=8, seed=3)
    cfg = preset_config('tiny', steps=20, batch_size=16, log_every=10, checkpoint_every=100)
    train(cfg, corpus, out, resume=False, progress=False)
    return out / 'final', corpus


def test_sampler_outputs_and_determinism(tiny_checkpoint):
    from dcgrasp_ros.core.common.rotation import rot6d_to_axis_angle
    from dcgrasp_ros.core.diffusion.sampler import DiffusionSampler
    path, corpus = tiny_checkpoint
    s = DiffusionSampler.from_checkpoint(path, expected_hand_id='synthetic-hand')
    N = 5
    args = (corpus.bps[:1], corpus.rest_vertices[:N], corpus.direction[:N], corpus.root_distance[:N])
    a = s.sample(*args, ddim_steps=8, generator=torch.Generator().manual_seed(0))
    b = s.sample(*args, ddim_steps=8, generator=torch.Generator().manual_seed(0))
    c = s.sample(*args, ddim_steps=8, eta=1.0, guidance_shape=0.0, guidance_pose=3.0,
                 generator=torch.Generator().manual_seed(1))
    assert a.distance_profile.shape == (N, 12) and a.translation.shape == (N, 3)
    assert a.rot6d.shape == (N, 16, 6) and a.pose.shape == (N, 16, 3)
    assert torch.equal(a.pose, b.pose) and not torch.equal(a.pose, c.pose)
    assert torch.allclose(rot6d_to_axis_angle(a.rot6d), a.pose, atol=1e-4)
    assert bool(torch.isfinite(c.translation).all())
    # dropping the pose condition entirely is allowed
    u = s.sample(corpus.bps[:1], None, None, None, ddim_steps=4, generator=torch.Generator().manual_seed(0))
    assert u.translation.shape == (1, 3)


def test_sampler_rejects_bad_controls(tiny_checkpoint):
    from dcgrasp_ros.core.diffusion.sampler import DiffusionSampler
    path, corpus = tiny_checkpoint
    s = DiffusionSampler.from_checkpoint(path)
    bps, rest = corpus.bps[:1], corpus.rest_vertices[:1]
    with pytest.raises(ValueError, match='direction: norms'):
        s.sample(bps, rest, [[2.0, 0.0, 0.0]], [0.01], ddim_steps=2)
    with pytest.raises(ValueError, match='direction: a zero vector'):
        s.sample(bps, rest, [[0.0, 0.0, 0.0]], [0.01], ddim_steps=2)
    with pytest.raises(ValueError, match='root_distance'):
        s.sample(bps, rest, [[1.0, 0.0, 0.0]], [-0.01], ddim_steps=2)
    with pytest.raises(ValueError, match='bps'):
        s.sample(bps[:, :10], rest, [[1.0, 0.0, 0.0]], [0.01], ddim_steps=2)
    with pytest.raises(ValueError, match='num_inference_steps'):
        s.sample(bps, rest, [[1.0, 0.0, 0.0]], [0.01], ddim_steps=0)
    with pytest.raises(ValueError, match='hand_model_id'):
        DiffusionSampler.from_checkpoint(path, expected_hand_id='mano:0000')


def test_sampler_dp_guidance_lowers_the_energy(tiny_checkpoint):
    from dcgrasp_ros.core.diffusion.sampler import DiffusionSampler
    path, corpus = tiny_checkpoint
    s = DiffusionSampler.from_checkpoint(path)
    N = 4
    args = (corpus.bps[:1], corpus.rest_vertices[:N], corpus.direction[:N], corpus.root_distance[:N])
    goal = torch.full((3,), 0.05)

    def energy(profile, translation, rot6d):       # a stand-in for the pipeline's consistency energy
        return ((translation - goal) ** 2).sum(1) + (profile.mean(1) - 0.02) ** 2

    off = s.sample(*args, ddim_steps=10, generator=torch.Generator().manual_seed(0))
    on = s.sample(*args, ddim_steps=10, generator=torch.Generator().manual_seed(0), dp_guidance_fn=energy,
                  dp_guidance_scale=0.5)
    e_off = energy(off.distance_profile, off.translation, off.rot6d)
    e_on = energy(on.distance_profile, on.translation, on.rot6d)
    assert float(e_on.mean()) < float(e_off.mean())
    assert on.dp_energy.shape == (N,) and off.dp_energy is None


def test_cli_train_parser():
    import argparse
    from dcgrasp_ros.commands import train as cmd
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest='command')
    cmd.add_parser(sub)
    args = parser.parse_args(['train', '--data', 'd', '--out', 'o', '--config', 'small', '--steps', '7',
                              '--baseline', '--seed', '3', '--device', 'cpu'])
    assert args.steps == 7 and args.baseline and args.config == 'small' and args.seed == 3
    assert cmd.run(args) == 2                      # no such corpus: a clear message, exit code 2


def test_cli_train_end_to_end(tmp_path, monkeypatch, capsys):
    """`dcgrasp train` through the CLI entry point, the corpus loader replaced by a synthetic one."""
    import types
    from dcgrasp_ros import cli
    fake = types.ModuleType('dcgrasp_ros.core.data.corpus')
    fake.load_corpus = lambda d: synthetic_corpus(16, num_objects=4, seed=0)
    monkeypatch.setitem(sys.modules, 'dcgrasp_ros.core.data.corpus', fake)
    (tmp_path / 'corpus').mkdir()
    argv = ['train', '--data', str(tmp_path / 'corpus'), '--out', str(tmp_path / 'run'), '--config', 'tiny',
            '--steps', '3', '--seed', '1', '--device', 'cpu', '--no-progress']
    assert cli.main(argv) == 0
    assert 'trained 3 steps' in capsys.readouterr().out
    assert cli.main(argv) == 2                                   # refuses to overwrite without --resume
    assert cli.main(argv[:8] + ['5'] + argv[9:] + ['--resume', '--baseline']) == 2   # other model config
    assert cli.main(argv[:8] + ['5'] + argv[9:] + ['--resume']) == 0
    assert load_checkpoint(tmp_path / 'run' / 'final').training_summary['steps'] == 5


# ------------------------------------------------------------------------------------------
# Warm start (TrainConfig.init_from): a retrain on a new corpus starting from shipped weights
# ------------------------------------------------------------------------------------------
def test_warm_start_keeps_the_checkpoint_weights_and_normalisation(tiny_checkpoint, tmp_path):
    from dcgrasp_ros.core.training.trainer import Trainer
    ck_dir, _ = tiny_checkpoint
    ref = load_checkpoint(ck_dir)
    other = synthetic_corpus(24, num_objects=6, seed=7)          # another corpus, other statistics
    cfg = preset_config('tiny', steps=2, batch_size=8, log_every=1, checkpoint_every=100, init_from=str(ck_dir))
    t = Trainer(cfg, other, tmp_path / 'warm', resume=False, progress=False, rank=0, world=1,
                device=torch.device('cpu'))
    state = ref.model.state_dict()
    assert all(torch.equal(state[k], v) for k, v in t.ema.state_dict().items())
    assert torch.equal(t.norm.target_mean, ref.target_mean) and torch.equal(t.norm.target_std, ref.target_std)
    assert t.model_cfg.rest_vertex_ids == ref.model_config.rest_vertex_ids
    res = train(cfg, other, tmp_path / 'warm2', resume=False, progress=False)
    saved = load_checkpoint(res.checkpoint)
    moved = saved.model.state_dict()
    prov = saved.training_summary['warm_start']
    assert prov['training_data_version'] == ref.training_data_version
    assert prov['training_summary']['steps'] == ref.training_summary['steps']
    assert any(not torch.equal(state[k], moved[k]) for k in state)    # it trained from there
    cold = Trainer(preset_config('tiny', steps=2, batch_size=8), other, tmp_path / 'cold', resume=False,
                   progress=False, rank=0, world=1, device=torch.device('cpu'))
    assert not torch.equal(cold.norm.target_mean, ref.target_mean)


def test_warm_start_refuses_another_model_size(tiny_checkpoint, tmp_path):
    from dataclasses import replace
    ck_dir, corpus = tiny_checkpoint
    base = preset_config('tiny', steps=2, batch_size=8, init_from=str(ck_dir))
    cfg = replace(base, model=replace(base.model, width=base.model.width * 2))
    with pytest.raises(ValueError, match='init_from.*width'):
        train(cfg, corpus, tmp_path / 'bad', resume=False, progress=False)


# ------------------------------------------------------------------------------------------
# Contact-rich training (TrainConfig.min_vcon_pct, issue 14)
# ------------------------------------------------------------------------------------------
def test_min_vcon_trains_only_on_contact_rich_grasps(tmp_path):
    from dataclasses import asdict
    from dcgrasp_ros.core.training.trainer import Trainer
    c = asdict(synthetic_corpus(24, num_objects=6, seed=0))
    vcon = np.linspace(0.0, 40.0, 24).astype(np.float32)
    c['quality'] = {'vcon_pct': vcon}
    cfg = preset_config('tiny', steps=1, batch_size=4, min_vcon_pct=20.0)
    t = Trainer(cfg, c, tmp_path / 'rich', resume=False, progress=False, rank=0, world=1,
                device=torch.device('cpu'))
    full = Trainer(preset_config('tiny', steps=1, batch_size=4), c, tmp_path / 'all', resume=False,
                   progress=False, rank=0, world=1, device=torch.device('cpu'))
    kept = t.train_idx.numpy()
    assert len(kept) > 0 and (vcon[kept] >= 20.0).all()
    assert set(kept) == {int(i) for i in full.train_idx if vcon[int(i)] >= 20.0}
    assert torch.equal(t.val_idx, full.val_idx)                   # validation keeps every grasp
    with pytest.raises(ValueError, match='min_vcon_pct'):
        Trainer(preset_config('tiny', steps=1, min_vcon_pct=50.0), c, tmp_path / 'none', resume=False,
                progress=False, rank=0, world=1, device=torch.device('cpu'))
    c.pop('quality')
    with pytest.raises(ValueError, match='no per-grasp V-Con'):
        Trainer(cfg, c, tmp_path / 'noq', resume=False, progress=False, rank=0, world=1,
                device=torch.device('cpu'))
    with pytest.raises(ValueError, match='min_vcon_pct'):
        TrainConfig(min_vcon_pct=100.0)
