"""Single views of the corpus objects as the pipeline sees a request (issues 13 and 14).

The corpus' own single views (``data.views``, corpus v2) are raw renders: the observed points,
downsampled and centred. A single-view request goes through more than that in the pipeline
(``pipeline.grasp_pipeline.request_cloud``): the table points are dropped, the hidden back is
completed by mirroring (``view_completion='mirror'``), and with a checkpoint trained on table
scenes the support plane enters the BPS as a patch. A model trained on the raw views sees at
inference an input it never saw in training. Measured with the corpus-v3 fine-tune: adding
the patch to single views that had none in training cost 3.8 mm of single-view r-Dist
(BENCHMARKS.md, "Corpus v3 and table codes").

:func:`build_scene_views` renders every object of a finished corpus again and encodes each
view through ``request_cloud`` and ``candidates.encode_cloud``, the pipeline's own functions:

* the object is rebuilt from the corpus seed (``data.corpus.object_seed``) and checked point
  for point against the stored cloud, so a changed object generator fails loudly;
* objects on a support plane (corpus v3 ``object_plane``) are rendered standing on it
  (``data.views.render_scene_views``), and their request carries the plane: table points are
  dropped and, with ``table_patch``, the plane's patch is encoded with the cloud;
* objects without a plane are rendered as the corpus rendered them (upright on a table the
  request does not name: its leftovers stay in the cloud, as for a request without a plane).

The result is a directory ``OUT/shard_XXXX.npz`` (one per corpus shard, resumable) with
``object_global_index (O,)``, ``object_view_bps (O, V, B)``, ``object_view_centre (O, V, 3)``
(the cloud centre in the object frame; the grasp's translation label is relative to it) and
``object_view_valid (O, V)``, and a ``manifest.json`` naming the corpus signature, the view
and pipeline settings and the patch. ``TrainConfig.scene_views`` trains on it
(:func:`with_scene_views`); the checkpoint then records ``table_patch['views']`` and the
pipeline encodes single views with the table.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from dcgrasp_ros.core.data.corpus import FAMILIES, MANIFEST, object_seed, read_manifest
from dcgrasp_ros.core.data.training_objects import sample_training_object
from dcgrasp_ros.core.data.views import MIN_VIEW_POINTS, ViewConfig, render_scene_views
from dcgrasp_ros.core.geometry.bps import BasisPointSet
from dcgrasp_ros.core.pipeline.candidates import encode_cloud
from dcgrasp_ros.core.pipeline.config import GraspRequest, PipelineConfig
from dcgrasp_ros.core.pipeline.grasp_pipeline import request_cloud

__all__ = ['build_scene_views', 'load_scene_views', 'with_scene_views', 'SCENE_VIEWS_VERSION']

SCENE_VIEWS_VERSION = 1
VIEW_SEED_TAG = 19
"""The views' generator is seeded ``[object_seed, VIEW_SEED_TAG]`` (the corpus' own use 13)."""


def _pipeline_fields(config: PipelineConfig) -> dict:
    """The pipeline settings that shape a single view's cloud (recorded in the manifest)."""
    return {'max_points': int(config.max_points), 'view_completion': config.view_completion,
            'view_completion_margin_m': float(config.view_completion_margin_m),
            'view_denoise_iterations': int(config.view_denoise_iterations),
            'support_plane_threshold_m': float(config.support_plane_threshold_m)}


def object_scene_views(obj, plane, bps, rng: np.random.Generator, view_config: ViewConfig,
                       pipeline_config: PipelineConfig, table_patch: dict | None):
    """``(codes (V, B), centres (V, 3), valid (V,))`` of one corpus object ``obj`` (its mesh in
    the object frame) on ``plane`` ``[n, d]`` or None: each view rendered, then preprocessed
    and encoded by the pipeline's own functions. A view the pipeline would refuse (fewer than
    ``MIN_VIEW_POINTS`` points, or too few above the table) is invalid, zeros."""
    V, B = int(view_config.num_views), int(bps.num_points)
    codes, centres, valid = np.zeros((V, B), np.float32), np.zeros((V, 3), np.float32), np.zeros(V, bool)
    patch = None if table_patch is None else dict(table_patch, views=True)
    for i, (points, eye) in enumerate(render_scene_views(obj.mesh, plane, rng, view_config)):
        points = np.asarray(points, np.float64)
        if points.shape[0] < MIN_VIEW_POINTS:
            continue
        request = GraspRequest(direction=(0.0, 0.0, -1.0), root_distance=0.08, viewpoint=eye.tolist(),
                               support_plane=None if plane is None else np.asarray(plane).tolist())
        try:
            cloud, _ = request_cloud(points, None, request, pipeline_config,
                                     int(rng.integers(0, 2 ** 62)), torch.float32, torch.device('cpu'))
        except ValueError:                          # what the pipeline would refuse to grasp
            continue
        codes[i] = encode_cloud(bps, cloud, patch)[0].numpy()
        centres[i] = cloud.centre
        valid[i] = True
    return codes, centres, valid


def build_scene_views(corpus_dir, out_dir, *, view_config: ViewConfig | None = None,
                      pipeline_config: PipelineConfig | None = None, table_patch: dict | None = None,
                      progress: bool = True, log=print) -> dict:
    """Render and encode the scene views of every object of the corpus in ``corpus_dir`` into
    ``out_dir`` (see the module docstring); shards already written are kept (resume). Returns
    the manifest."""
    from tqdm import tqdm
    corpus_dir, out_dir = Path(corpus_dir), Path(out_dir)
    view_config = view_config or ViewConfig()
    man = read_manifest(corpus_dir, 'corpus')
    pipeline_config = pipeline_config or PipelineConfig(checkpoint='none')
    manifest = {'version': SCENE_VIEWS_VERSION, 'corpus_signature': man.get('signature'),
                'num_views': int(view_config.num_views), 'face_on_views': int(view_config.face_on_views),
                'elevation_range_deg': list(view_config.elevation_range_deg),
                'noise_range_m': list(view_config.noise_range_m),
                'table_fraction_range': list(view_config.table_fraction_range),
                'pipeline': _pipeline_fields(pipeline_config), 'table_patch': table_patch}
    out_dir.mkdir(parents=True, exist_ok=True)
    mpath = out_dir / MANIFEST
    if mpath.is_file():
        old = json.loads(mpath.read_text())
        if {k: v for k, v in old.items() if k != 'complete'} != manifest:
            raise ValueError(f'out: {str(out_dir)!r} holds scene views of other settings '
                             f'({old}); choose another directory')
    mpath.write_text(json.dumps(dict(manifest, complete=False), indent=1))
    b = man.get('bps') or {}
    bps = BasisPointSet(int(b.get('num_points', 4096)), float(b.get('radius', 0.15)), int(b.get('seed', 0)))
    shards = sorted(corpus_dir.glob('shard_*.npz'))
    seed = int(man['seed'])
    bar = tqdm(total=len(shards), desc='scene views', unit='shard', disable=not progress)
    for path in shards:
        target = out_dir / path.name
        if target.is_file():
            bar.update(1)
            continue
        z = np.load(path)
        planes = z['object_plane'] if 'object_plane' in z.files else None
        rows = []
        for j, gi in enumerate(z['object_global_index']):
            s = object_seed(seed, int(gi))
            obj = sample_training_object(np.random.default_rng(s), FAMILIES[int(z['object_family'][j])])
            if not np.allclose(obj.points, z['object_points'][j], atol=1e-5):
                raise ValueError(f'corpus object {int(gi)} ({z["object_name"][j]}): the object generator '
                                 'no longer rebuilds it; scene views need the code that built the corpus')
            plane = None if planes is None or not np.isfinite(planes[j]).all() else planes[j].astype(np.float64)
            rows.append(object_scene_views(obj, plane, bps, np.random.default_rng([s, VIEW_SEED_TAG]),
                                           view_config, pipeline_config,
                                           table_patch if plane is not None else None))
        tmp = target.with_suffix('.tmp.npz')
        np.savez(tmp, object_global_index=z['object_global_index'],
                 object_view_bps=np.stack([r[0] for r in rows]),
                 object_view_centre=np.stack([r[1] for r in rows]),
                 object_view_valid=np.stack([r[2] for r in rows]))
        tmp.replace(target)
        bar.update(1)
    bar.close()
    mpath.write_text(json.dumps(dict(manifest, complete=True), indent=1))
    log(f'scene views: {len(shards)} shards in {out_dir}')
    return manifest


def load_scene_views(directory) -> tuple[dict, dict]:
    """``(manifest, arrays)`` of a complete scene-views directory, arrays keyed by the
    ``object_*`` names and concatenated over its shards."""
    d = Path(directory)
    man = read_manifest(d, 'scene_views', 'dcgrasp corpus --out CORPUS --scene-views DIR')
    if not man.get('complete'):
        raise ValueError(f'scene_views: {str(d)!r} is not complete; run the same command again to resume')
    parts = [np.load(p) for p in sorted(d.glob('shard_*.npz')) if not p.name.endswith('.tmp.npz')]
    keys = ('object_global_index', 'object_view_bps', 'object_view_centre', 'object_view_valid')
    return man, {k: np.concatenate([p[k] for p in parts]) for k in keys}


def with_scene_views(corpus, directory, table_patch: dict | None):
    """A copy of the loaded corpus whose single views are the scene views in ``directory``
    (matched by ``object_global_index``; the corpus signature and the patch must match:
    ``table_patch`` is the training's, None without table codes)."""
    man, arrays = load_scene_views(directory)
    sig = (getattr(corpus, 'manifest', None) or {}).get('signature')
    if man.get('corpus_signature') != sig:
        raise ValueError(f'scene_views: {str(directory)!r} was built for corpus {man.get("corpus_signature")!r}, '
                         f'the training corpus is {sig!r}')
    if (man.get('table_patch') or None) != (table_patch or None):
        raise ValueError(f'scene_views: built with table_patch {man.get("table_patch")!r}, the training '
                         f'uses {table_patch!r} (TrainConfig.table_codes and the views must agree)')
    where = {int(g): i for i, g in enumerate(arrays['object_global_index'])}
    missing = [int(g) for g in corpus.object_global_index if int(g) not in where]
    if missing:
        raise ValueError(f'scene_views: {len(missing)} corpus objects have no views (first {missing[:5]})')
    rows = np.array([where[int(g)] for g in corpus.object_global_index], np.int64)
    return replace(corpus, object_view_bps=arrays['object_view_bps'][rows],
                   object_view_centre=arrays['object_view_centre'][rows],
                   object_view_valid=arrays['object_view_valid'][rows])

