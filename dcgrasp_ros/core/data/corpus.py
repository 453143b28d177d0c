"""The synthetic training corpus: build (procedural objects + grasp synthesis) and load.

On-disk format (``CORPUS_FORMAT_VERSION``), one directory::

    manifest.json        version, seed, preset and its settings, counts, acceptance per
                         family / grasp type / rejection reason, hand id, k, BPS settings,
                         build time and throughput; "complete" once every shard is done
    shard_0000.npz       one shard = ``objects_per_shard`` consecutive objects

Every shard holds per-object arrays (``object_*``, O rows) and per-sample arrays (N rows):

* per object: ``object_global_index (O,)`` int64 (the object's index in the corpus, also the
  sample's ``object_id``), ``object_name (O,)`` str (``<family>-<hash>``), ``object_family
  (O,)`` int8 into ``training_objects.FAMILIES``, ``object_extent (O, 3)`` m,
  ``object_points / object_normals (O, 2048, 3)`` float32 (object-centric: cloud bounding-box
  centre at the origin), ``object_bps (O, 4096)`` float32, ``object_attempts / object_accepted
  (O, T)`` int32 per grasp type;
* per sample: ``object_index (N,)`` (row in this shard's objects), ``object_id (N,)``,
  ``beta (N, 10)``, ``direction (N, 3)`` and ``root_distance (N,)`` (achieved), ``translation
  (N, 3)``, ``pose (N, 16, 3)`` axis-angle, ``rot6d (N, 16, 6)``, ``distance_profile (N, k)``,
  ``grasp_type (N,)`` int8 into ``synthesis.GRASP_TYPES``, ``target_direction (N, 3)``,
  ``target_root_distance (N,)`` (the sampled controls) and ``quality_<name> (N,)``
  (``synthesis.QUALITY_KEYS``: ``max_penetration_m``, ``contact_dist_m``, ...);
* v3: ``object_plane (O, 4)`` float32, the support plane ``[n, d]`` each object stands on
  (object frame, ``n`` up; NaN rows for objects without one) and ``quality_table_clearance_m``;
* ``format_version ()`` and ``signature ()`` (preset, seed, hand id, settings): a shard is
  reused on resume only when both match.

Shard ``s`` depends only on (seed, preset, s): objects and grasps use generators seeded from
(seed, global object index), so a build is deterministic for a seed whatever the number of
workers or interruptions.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from dcgrasp_ros.core.geometry.bps import BasisPointSet
from dcgrasp_ros.core.common.constants import BPS_SIZE
from dcgrasp_ros.core.data.synthesis import GRASP_TYPES, QUALITY_KEYS, GraspSynthesizer, SynthesisConfig
from dcgrasp_ros.core.data.training_objects import FAMILIES, sample_training_object
from dcgrasp_ros.core.data.views import ViewConfig, object_view_codes

__all__ = ['CORPUS_FORMAT_VERSION', 'PRESETS', 'CorpusPreset', 'CorpusArrays', 'build_corpus',
           'load_corpus', 'shard_path', 'object_seed', 'corpus_object_mesh', 'GRASP_TYPES', 'FAMILIES']

CORPUS_FORMAT_VERSION = 1
MANIFEST = 'manifest.json'
OPTIONAL_QUALITY = ('sim_displacement_cm',)
"""Per-sample quality values only some shards carry (v2: the simulated subsample)."""
VIEW_KEYS = ('object_view_bps', 'object_view_centre', 'object_view_valid')
"""Per-object single-view arrays of v2 shards (``data.views``)."""
WORKER_SHARDS = 6
"""Shards a worker process builds before it is replaced by a fresh one."""


@dataclass(frozen=True)
class CorpusPreset:
    name: str
    num_objects: int
    candidates_per_object: int
    objects_per_shard: int
    iterations: int
    batch_size: int
    families: tuple = FAMILIES
    synthesis: tuple = ()              # (name, value) SynthesisConfig overrides (v2)
    sim_per_object: int = 0            # accepted grasps simulated per object (manifest)
    views_per_object: int = 0          # single-view BPS codes per object (data.views)
    sim_every: int = 1                 # only every sim_every-th object is simulated
    table_share: float = 0.0           # objects standing on a support plane (v3, issue 13)


PRESET_V2_FIELDS = {'synthesis': (), 'sim_per_object': 0, 'views_per_object': 0, 'sim_every': 1,
                    'table_share': 0.0}
"""CorpusPreset fields added for v2 and v3, with the defaults left out of older signatures."""
FLAT_SHARE = 0.5
"""Of the objects on a table, the share lying on their largest face (the smallest extent up,
as a phone or a plate lies); the others stand on a random face of their bounding box."""

V2_SYNTHESIS = (
    # no poke / touch (they do not hold); lateral and pinch sampled more often
    ('type_probs', (0.34, 0.24, 0.18, 0.24, 0.0, 0.0)),
    ('w_torque', 3.0),                 # the torque half of the net-wrench residual
    ('w_contact', 120.0),              # 60 -> 120, w_close 5 -> 10: more pinch / tripod kept
    ('w_close', 10.0),
    ('w_root', 3000.0),                # the sampled r is reached better (v1: 17 mm median error)
    ('root_weight_power_wrap', 1.0),
    ('min_wrench_quality', 0.0),       # force closure (epsilon > 0) for every kept grasp
)

V3_SYNTHESIS = tuple((k, v) for k, v in V2_SYNTHESIS if k not in ('type_probs', 'w_close')) + (
    # issue 14, V-Con: more power wraps (22 % V-Con in a 6-object pilot against 8 % for pinches),
    # few lateral candidates (1-2 % accepted), and the closing pull on whole fingers
    ('type_probs', (0.45, 0.22, 0.18, 0.15, 0.0, 0.0)),
    ('close_whole_fingers', True),
    ('w_close', 120.0),
)


PRESET_V2 = CorpusPreset('v2', num_objects=540, candidates_per_object=128, objects_per_shard=6,
                         iterations=100, batch_size=128, synthesis=V2_SYNTHESIS, sim_per_object=3,
                         sim_every=3, views_per_object=6)
"""Corpus v2; v3 and v4 are this preset with the fields their ``replace`` names changed."""


PRESETS = {
    # tests: two objects, one small batch each, a handful of accepted grasps, seconds
    'smoke': CorpusPreset('smoke', num_objects=2, candidates_per_object=12, objects_per_shard=1,
                          iterations=60, batch_size=12, families=('cylinder', 'rounded_box')),
    # this machine (2 CPU cores): 900 objects x 128 candidates, one batch per object. On
    # 8 objects one process gave 7.3 accepted grasps/s at 47 % acceptance (after the
    # metrics re-check went to kd-trees, the contact groups were vectorised, the capsule
    # neighbours refreshed every 20 iterations and w_stability went to 3); the first
    # version (32 candidates, 2 workers) gave 2.2/s. The build's measured throughput is in
    # its manifest and in docs/corpus/README.md.
    'default': CorpusPreset('default', num_objects=900, candidates_per_object=128,
                            objects_per_shard=6, iterations=100, batch_size=128),
    # corpus v2 (issue 14: grasps that hold): holding types only, wrench-space filter and
    # torque energy, stronger contact and root-distance terms; 3 grasps of every third object
    # simulated (GraspTTA protocol) for the manifest; 6 single-view codes per object (5 at
    # 25-55 deg elevation, 1 face-on) for partial-view training. A 24-object pilot took 236 s
    # on 2 workers of the shared CPU (37 % accepted, 4 sims per object, no views): ~20 s per
    # object and worker, so 540 objects are sized for ~75-80 min.
    'v2': PRESET_V2,
    # corpus v3 (issues 13/14): v2 plus half of the objects standing on a table (E_table, the
    # below-table filter, no directions from under it; the plane stored per object) and the
    # contact-richer settings of V3_SYNTHESIS
    'v3': replace(PRESET_V2, name='v3', synthesis=V3_SYNTHESIS, table_share=0.5),
    # corpus v4 (issues 13/14): v3's table scenes with v2's grasps (V2_SYNTHESIS: finger-pad
    # closing, w_close 10, v2's type mix), to separate the tables from whole-finger closing;
    # a model fine-tuned on it did no better than on v3 (BENCHMARKS.md, "Corpus v3 and table codes")
    'v4': replace(PRESET_V2, name='v4', table_share=0.5),
    # a bigger machine
    'large': CorpusPreset('large', num_objects=3000, candidates_per_object=128,
                          objects_per_shard=20, iterations=200, batch_size=128),
}


def shard_path(out_dir, index: int) -> Path:
    return Path(out_dir) / f'shard_{index:04d}.npz'


def _signature(preset: CorpusPreset, seed: int, hand_id: str, synth: SynthesisConfig) -> str:
    """What a shard's content depends on. The object count is the preset's nominal one, so
    a build truncated with ``num_objects`` (or extended) reuses the same shards."""
    if preset.name in PRESETS:
        preset = replace(preset, num_objects=PRESETS[preset.name].num_objects)
    fields_ = {k: v for k, v in asdict(preset).items()
               if k not in PRESET_V2_FIELDS or v != PRESET_V2_FIELDS[k]}
    blob = json.dumps({'preset': fields_, 'seed': seed, 'hand': hand_id,
                       'synthesis': synth.signature_repr(), 'version': CORPUS_FORMAT_VERSION},
                      sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def _synthesis_config(preset: CorpusPreset) -> SynthesisConfig:
    return SynthesisConfig(iterations=preset.iterations, batch_size=preset.batch_size,
                           **dict(preset.synthesis))


# ---------------------------------------------------------------------------------------
# Building one shard (runs in the main process or in a worker)
# ---------------------------------------------------------------------------------------
_WORKER: dict = {}


def _worker_state(hand_source: str | None, preset: CorpusPreset):
    key = (hand_source, preset.name, preset.synthesis)
    if _WORKER.get('key') != key:
        from dcgrasp_ros.core.hand.model import load_hand_model
        hand = load_hand_model(hand_source)
        _WORKER.update(key=key, hand=hand,
                       synth=GraspSynthesizer(hand, _synthesis_config(preset)),
                       bps=BasisPointSet(BPS_SIZE))
    return _WORKER


def object_seed(seed: int, index: int) -> int:
    """The seed of corpus object ``index`` in a build seeded ``seed`` (its shape and its grasps)."""
    return int(np.random.SeedSequence([int(seed), int(index), 7]).generate_state(1)[0])


def build_shard(shard: int, preset: CorpusPreset, seed: int,
                hand_source: str | None = None) -> dict:
    """Arrays of shard ``shard`` (see the module docstring); deterministic."""
    state = _worker_state(hand_source, preset)
    synth: GraspSynthesizer = state['synth']
    bps: BasisPointSet = state['bps']
    first = shard * preset.objects_per_shard
    last = min(preset.num_objects, first + preset.objects_per_shard)
    per_obj, samples = [], []
    for local, index in enumerate(range(first, last)):
        family = preset.families[index % len(preset.families)]
        rng = np.random.default_rng(object_seed(seed, index))
        obj = sample_training_object(rng, family)
        gen = torch.Generator().manual_seed(object_seed(seed, index) % (2 ** 62))
        plane = support_plane(obj.points, obj.extent, preset.table_share,
                              np.random.default_rng([object_seed(seed, index), 17]))
        res = synth.synthesize(obj.points, obj.normals, obj.sdf,
                               preset.candidates_per_object, gen, plane=plane)
        sim = _simulate_some(synth.hand, obj, res,
                             preset.sim_per_object if index % preset.sim_every == 0 else 0,
                             np.random.default_rng([object_seed(seed, index), 11]))
        code = bps.encode(obj.points)[0].numpy().astype(np.float32)   # (4096,)
        per_obj.append(dict(global_index=index, name=obj.object_id,
                            family=FAMILIES.index(family), extent=obj.extent,
                            points=obj.points, normals=obj.normals, bps=code,
                            attempts=res.attempts, accepted=res.accepted,
                            rejections=res.rejections,
                            plane=np.full(4, np.nan) if plane is None else plane))
        if preset.views_per_object:
            vc = ViewConfig(num_views=preset.views_per_object)
            per_obj[-1]['views'] = object_view_codes(
                obj.mesh, bps, np.random.default_rng([object_seed(seed, index), 13]), vc)
        samples.append((local, index, res, sim))
    out = {
        'format_version': np.int64(CORPUS_FORMAT_VERSION),
        'object_global_index': np.array([o['global_index'] for o in per_obj], np.int64),
        'object_name': np.array([o['name'] for o in per_obj]),
        'object_family': np.array([o['family'] for o in per_obj], np.int8),
        'object_extent': np.stack([o['extent'] for o in per_obj]).astype(np.float32),
        'object_points': np.stack([o['points'] for o in per_obj]).astype(np.float32),
        'object_normals': np.stack([o['normals'] for o in per_obj]).astype(np.float32),
        'object_bps': np.stack([o['bps'] for o in per_obj]),
        'object_attempts': np.stack([o['attempts'] for o in per_obj]).astype(np.int32),
        'object_accepted': np.stack([o['accepted'] for o in per_obj]).astype(np.int32),
    }
    if preset.table_share > 0:
        out['object_plane'] = np.stack([o['plane'] for o in per_obj]).astype(np.float32)
    if preset.views_per_object:
        for i, key in enumerate(VIEW_KEYS):
            out[key] = np.stack([o['views'][i] for o in per_obj])
    reasons = sorted({k for o in per_obj for k in o['rejections']})
    for k in reasons:
        out[f'object_rejected_{k}'] = np.array([o['rejections'].get(k, 0) for o in per_obj],
                                               np.int32)
    fields_ = ('beta', 'direction', 'root_distance', 'translation', 'pose', 'rot6d',
               'distance_profile', 'target_direction', 'target_root_distance')
    for f in fields_:
        out[f] = np.concatenate([getattr(r, f) for _, _, r, _ in samples]).astype(np.float32)
    out['grasp_type'] = np.concatenate([r.grasp_type for _, _, r, _ in samples]).astype(np.int8)
    out['object_index'] = np.concatenate([np.full(len(r), l, np.int32)
                                          for l, _, r, _ in samples])
    out['object_id'] = np.concatenate([np.full(len(r), g, np.int64) for _, g, r, _ in samples])
    for k in QUALITY_KEYS:
        out[f'quality_{k}'] = np.concatenate([r.quality[k] for _, _, r, _ in samples]
                                             ).astype(np.float32)
    if preset.sim_per_object:
        out['quality_sim_displacement_cm'] = np.concatenate([m for *_, m in samples])
    return out


def support_plane(points: np.ndarray, extent: np.ndarray, share: float,
                  rng: np.random.Generator) -> np.ndarray | None:
    """The table an object stands on (corpus v3), ``[n, d]`` (4,) in the object frame with
    ``n`` up and the object's lowest point on it, or None: with probability ``share`` a table,
    and then with :data:`FLAT_SHARE` the object lies on its largest face (smallest extent up),
    else on a random face of its bounding box (either sign of a random axis). Draws three
    numbers from ``rng`` whatever the outcome."""
    u = rng.random(3)
    if u[0] >= share:
        return None
    axis = int(np.argmin(extent)) if u[1] < FLAT_SHARE else int(u[2] * 3) % 3
    sign = 1.0 if (u[2] * 6) % 2 < 1 else -1.0
    n = np.zeros(3)
    n[axis] = sign
    d = -float((np.asarray(points, np.float64) @ n).min())
    return np.r_[n, d]


def _simulate_some(hand, obj, res, count: int, rng: np.random.Generator) -> np.ndarray:
    """GraspTTA-protocol simulation displacement (cm, ``metrics.simulation``) of ``count``
    random accepted grasps of one object, NaN for the others (and everywhere without
    pybullet), ``(N,)`` float32."""
    out = np.full(len(res), np.nan, np.float32)
    if count <= 0 or not len(res):
        return out
    from dcgrasp_ros.core.metrics import simulation
    from dcgrasp_ros.core.metrics.context import ObjectContext
    if not simulation.pybullet_available():
        return out
    rows = np.sort(rng.choice(len(res), size=min(count, len(res)), replace=False))
    dt = hand.dtype
    with torch.no_grad():
        verts = hand(torch.as_tensor(res.translation[rows], dtype=dt),
                     torch.as_tensor(res.pose[rows], dtype=dt),
                     torch.as_tensor(res.beta[rows], dtype=dt)).vertices.numpy()
    ctx = ObjectContext(obj.points, obj.normals, mesh=obj.mesh)
    faces = hand.faces.numpy()
    for i, v in zip(rows, verts):
        out[i] = simulation.simulate_grasp(v, faces, ctx).displacement_cm
    return out


def _build_shard_job(args):
    shard, preset, seed, hand_source = args
    torch.set_num_threads(1)
    t0 = time.time()
    arrays = build_shard(shard, preset, seed, hand_source)
    return shard, arrays, time.time() - t0


def _save_shard(path: Path, arrays: dict, signature: str) -> None:
    tmp = path.with_suffix('.tmp.npz')
    np.savez_compressed(tmp, signature=np.array(signature), **arrays)
    os.replace(tmp, path)


def _shard_done(path: Path, signature: str, num_objects: int | None = None) -> bool:
    if not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return (int(z['format_version']) == CORPUS_FORMAT_VERSION
                    and str(z['signature']) == signature
                    and (num_objects is None
                         or int(z['object_family'].shape[0]) == num_objects))
    except Exception:  # noqa: BLE001 - a torn or foreign file is rebuilt
        return False


# ---------------------------------------------------------------------------------------
def _manifest(out_dir: Path, preset: CorpusPreset, seed: int, hand, signature: str,
              num_shards: int, elapsed_s: float, complete: bool) -> dict:
    per_family = {f: {'attempts': 0, 'accepted': 0, 'objects': 0} for f in preset.families}
    per_type = {t: {'attempts': 0, 'accepted': 0} for t in GRASP_TYPES}
    rejections: dict[str, int] = {}
    num_samples = num_objects = done = 0
    quality: dict[str, list] = {'grasp_type': [], 'root_error_m': [], 'sim_displacement_cm': [],
                                'wrench_quality': [], 'num_contact_vertices': []}
    for s in range(num_shards):
        path = shard_path(out_dir, s)
        if not _shard_done(path, signature):
            continue
        done += 1
        with np.load(path, allow_pickle=False) as z:
            n = int(z['grasp_type'].shape[0])
            quality['grasp_type'].append(z['grasp_type'].astype(np.int64))
            for k in list(quality)[1:]:
                quality[k].append(z[f'quality_{k}'] if f'quality_{k}' in z.files
                                  else np.full(n, np.nan, np.float32))
            fam = z['object_family']
            att, acc = z['object_attempts'], z['object_accepted']
            num_samples += int(z['grasp_type'].shape[0])
            num_objects += int(fam.shape[0])
            for i, fi in enumerate(fam):
                rec = per_family[FAMILIES[int(fi)]]
                rec['attempts'] += int(att[i].sum())
                rec['accepted'] += int(acc[i].sum())
                rec['objects'] += 1
            for ti, t in enumerate(GRASP_TYPES):
                per_type[t]['attempts'] += int(att[:, ti].sum())
                per_type[t]['accepted'] += int(acc[:, ti].sum())
            for k in z.files:
                if k.startswith('object_rejected_'):
                    name = k[len('object_rejected_'):]
                    rejections[name] = rejections.get(name, 0) + int(z[k].sum())
    for rec in list(per_family.values()) + list(per_type.values()):
        rec['rate'] = round(rec['accepted'] / rec['attempts'], 4) if rec['attempts'] else None
    attempts = sum(r['attempts'] for r in per_type.values())
    bps = BasisPointSet(BPS_SIZE)
    return {
        'format_version': CORPUS_FORMAT_VERSION, 'complete': complete, 'seed': seed,
        'preset': asdict(preset), 'signature': signature, 'hand_id': hand.hand_id,
        'k': hand.num_profile_vertices, 'bps': {'num_points': bps.num_points,
                                                'radius': bps.radius, 'seed': bps.seed},
        'synthesis': repr(_synthesis_config(preset)),
        'families': list(FAMILIES), 'grasp_types': list(GRASP_TYPES),
        'num_shards': num_shards, 'shards_done': done, 'num_objects': num_objects,
        'num_samples': num_samples, 'attempts': attempts,
        'acceptance_rate': round(num_samples / attempts, 4) if attempts else None,
        'acceptance_per_family': per_family, 'acceptance_per_type': per_type,
        'rejections': rejections, 'quality_per_type': _quality_per_type(quality),
        'build_time_s': round(elapsed_s, 1),
        'accepted_per_s': round(num_samples / elapsed_s, 3) if elapsed_s > 0 else None,
    }


def _median(x: np.ndarray, scale: float = 1.0):
    x = x[np.isfinite(x)]
    return round(float(np.median(x)) * scale, 3) if len(x) else None


def _quality_per_type(q: dict) -> dict:
    """Per grasp type (and 'all'): median |r - r_sampled| (mm), epsilon wrench quality and
    contact vertices, and the simulated subsample's count, median displacement (cm) and
    shares under 2 and 5 cm."""
    if not q['grasp_type']:
        return {}
    cat = {k: np.concatenate(v) for k, v in q.items()}
    out = {}
    for name, sel in [(t, cat['grasp_type'] == i) for i, t in enumerate(GRASP_TYPES)] + \
            [('all', np.ones_like(cat['grasp_type'], bool))]:
        if not sel.any():
            continue
        sim = cat['sim_displacement_cm'][sel]
        sim = sim[np.isfinite(sim)]
        out[name] = {'grasps': int(sel.sum()),
                     'root_error_median_mm': _median(cat['root_error_m'][sel], 1000.0),
                     'wrench_quality_median': _median(cat['wrench_quality'][sel]),
                     'contact_vertices_median': _median(cat['num_contact_vertices'][sel]),
                     'simulated': int(len(sim)), 'sim_median_cm': _median(sim),
                     'sim_lt2': round(float((sim < 2).mean()), 3) if len(sim) else None,
                     'sim_lt5': round(float((sim < 5).mean()), 3) if len(sim) else None}
    return out


def _resolve_preset(preset: str | CorpusPreset, num_objects: int | None,
                    candidates_per_object: int | None) -> CorpusPreset:
    """The preset by name, with the object count and candidates per object overridden."""
    if isinstance(preset, str):
        if preset not in PRESETS:
            raise ValueError(f'preset: {preset!r} is not one of {sorted(PRESETS)}')
        preset = PRESETS[preset]
    if num_objects is not None:
        if int(num_objects) < 1:
            raise ValueError(f'num_objects: {num_objects} must be >= 1')
        preset = replace(preset, num_objects=int(num_objects))
    if candidates_per_object is not None:
        if not 1 <= int(candidates_per_object) <= 4096:
            raise ValueError(f'candidates_per_object: {candidates_per_object} outside [1, 4096]')
        preset = replace(preset, candidates_per_object=int(candidates_per_object),
                         batch_size=min(int(candidates_per_object), 4096))
    return preset


def _shards_todo(out: Path, preset: CorpusPreset, signature: str, resume: bool) -> list[int]:
    """Shards to build: all, or (``resume``) those not finished with this signature."""
    num_shards = -(-preset.num_objects // preset.objects_per_shard)

    def expected(s):                       # objects in shard s
        return min(preset.objects_per_shard, preset.num_objects - s * preset.objects_per_shard)
    return [s for s in range(num_shards)
            if not (resume and _shard_done(shard_path(out, s), signature, expected(s)))]


def _previous_build_time(mpath: Path, signature: str, resume: bool) -> float:
    """Build time already spent on this corpus (resumed builds add to it)."""
    if not (resume and mpath.is_file()):
        return 0.0
    try:
        old = json.loads(mpath.read_text())
    except (OSError, ValueError):
        return 0.0
    return float(old.get('build_time_s') or 0.0) if old.get('signature') == signature else 0.0


@dataclass
class _Build:
    """One build's fixed settings; ``write_manifest`` rewrites manifest.json and appends a
    CORPUS_PARTIAL / CORPUS_READY status line."""
    out: Path
    preset: CorpusPreset
    seed: int
    hand: object
    signature: str
    num_shards: int
    status_file: str | None
    prior_s: float
    t0: float = field(default_factory=time.time)

    def write_manifest(self, complete: bool) -> dict:
        man = _manifest(self.out, self.preset, self.seed, self.hand, self.signature, self.num_shards,
                        self.prior_s + time.time() - self.t0, complete=complete)
        (self.out / MANIFEST).write_text(json.dumps(man, indent=1))
        if self.status_file:
            tag = 'CORPUS_READY' if complete else 'CORPUS_PARTIAL'
            with open(self.status_file, 'a') as fh:
                fh.write(f'{tag} {self.out.resolve()} {man["num_samples"]}\n')
        return man

    def finish_shard(self, s: int, arrays: dict) -> None:
        _save_shard(shard_path(self.out, s), arrays, self.signature)
        self.write_manifest(complete=False)


def _run_jobs(jobs: list, workers: int, finish, bar) -> None:
    """Build the shards of ``jobs`` here (one worker) or in fresh spawned worker processes."""
    if workers == 1 or len(jobs) <= 1:
        threads = torch.get_num_threads()
        try:
            for job in jobs:
                s, arrays, _ = _build_shard_job(job)
                finish(s, arrays)
                bar.update(1)
        finally:
            torch.set_num_threads(threads)
        return
    import multiprocessing as mp
    # fresh worker processes every few shards: on this machine a long-lived worker's shard
    # time grew from ~60 s to ~90 s over half an hour of building
    with mp.get_context('spawn').Pool(workers, maxtasksperchild=WORKER_SHARDS) as pool:
        for s, arrays, _ in pool.imap_unordered(_build_shard_job, jobs):
            finish(s, arrays)
            bar.update(1)


def build_corpus(out_dir, preset: str | CorpusPreset = 'smoke', seed: int = 0,
                 workers: int = 1, resume: bool = True, hand_source: str | None = None,
                 progress: bool = True, status_file: str | None = None,
                 num_objects: int | None = None,
                 candidates_per_object: int | None = None) -> dict:
    """Build (or finish) a corpus in ``out_dir``; returns the manifest.

    ``preset``: a name in ``PRESETS`` or a ``CorpusPreset``; ``num_objects`` overrides the
    preset's object count and ``candidates_per_object`` its candidates per object (one
    batch of at most 4096); ``resume`` keeps finished shards (same signature); ``workers``
    processes build shards in parallel (one torch thread each); ``status_file``: a line
    ``CORPUS_PARTIAL <dir> <n>`` is appended per finished shard and ``CORPUS_READY <dir> <n>``
    at the end.
    """
    preset = _resolve_preset(preset, num_objects, candidates_per_object)
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'seed: {seed!r} must be a non-negative integer')
    if not 1 <= int(workers) <= 64:
        raise ValueError(f'workers: {workers} outside [1, 64]')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from dcgrasp_ros.core.hand.model import load_hand_model
    hand = load_hand_model(hand_source)
    signature = _signature(preset, int(seed), hand.hand_id, _synthesis_config(preset))
    todo = _shards_todo(out, preset, signature, resume)
    build = _Build(out, preset, int(seed), hand, signature, -(-preset.num_objects // preset.objects_per_shard),
                   status_file, _previous_build_time(out / MANIFEST, signature, resume))
    from tqdm import tqdm
    bar = tqdm(total=build.num_shards, initial=build.num_shards - len(todo), desc='corpus shards',
               unit='shard', disable=not progress)
    _run_jobs([(s, preset, int(seed), hand_source) for s in todo], int(workers), build.finish_shard, bar)
    bar.close()
    return build.write_manifest(complete=True)


# ---------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------
@dataclass
class CorpusArrays:
    """A whole corpus in memory (numpy). Per-sample rows N, objects O."""
    object_bps: np.ndarray          # (O, 4096) float32
    object_points: np.ndarray       # (O, P, 3) float32
    object_normals: np.ndarray      # (O, P, 3) float32
    object_family: np.ndarray       # (O,) int8 into FAMILIES
    object_name: np.ndarray         # (O,) str
    object_global_index: np.ndarray  # (O,) int64
    object_index: np.ndarray        # (N,) int64 row into the object_* arrays
    object_id: np.ndarray           # (N,) int64 the object's global index
    shape: np.ndarray               # (N, 10) float32 beta
    direction: np.ndarray           # (N, 3) float32 unit (achieved)
    root_distance: np.ndarray       # (N,) float32 metres (achieved)
    translation: np.ndarray         # (N, 3) float32 metres
    pose: np.ndarray                # (N, 16, 3) float32 axis-angle
    rot6d: np.ndarray               # (N, 16, 6) float32
    distance_profile: np.ndarray    # (N, k) float32 metres
    grasp_type: np.ndarray          # (N,) int64 into GRASP_TYPES
    target_direction: np.ndarray    # (N, 3) float32 (sampled control)
    target_root_distance: np.ndarray  # (N,) float32
    quality: dict = field(default_factory=dict)   # name -> (N,) float32
    manifest: dict = field(default_factory=dict)
    object_view_bps: np.ndarray | None = None     # (O, V, 4096) float32 single-view codes (v2)
    object_view_centre: np.ndarray | None = None  # (O, V, 3) float32 their bbox centres, object frame
    object_view_valid: np.ndarray | None = None   # (O, V) bool
    object_plane: np.ndarray | None = None        # (O, 4) float32 support plane [n, d] (v3; NaN: none)
    GRASP_TYPES: tuple = GRASP_TYPES
    FAMILIES: tuple = FAMILIES

    def __len__(self) -> int:
        return int(self.grasp_type.shape[0])

    @property
    def beta(self) -> np.ndarray:
        return self.shape

    @property
    def bps(self) -> np.ndarray:
        """(N, 4096) float32 per-sample BPS (expanded from ``object_bps``)."""
        return self.object_bps[self.object_index]

    def sample_bps(self, index) -> np.ndarray:
        """BPS rows of the samples ``index`` (without expanding the whole corpus)."""
        return self.object_bps[self.object_index[index]]


def read_manifest(directory, field: str = 'directory',
                  command: str = 'dcgrasp corpus --out DIR') -> dict:
    """The manifest of a corpus (or scene-views) directory; ValueError naming ``field`` and
    the ``command`` that builds it when there is none."""
    mpath = Path(directory) / MANIFEST
    if not mpath.is_file():
        raise ValueError(f'{field}: {str(directory)!r} has no {MANIFEST}; build it with `{command}`')
    return json.loads(mpath.read_text())


def load_corpus(directory) -> CorpusArrays:
    """Load every finished shard of a corpus directory (format version checked)."""
    d = Path(directory)
    man = read_manifest(d)
    if man.get('format_version') != CORPUS_FORMAT_VERSION:
        raise ValueError(f'format_version: corpus {str(d)!r} has version '
                         f'{man.get("format_version")!r}, this code reads '
                         f'{CORPUS_FORMAT_VERSION}; rebuild it')
    sig = man.get('signature')
    obj_keys = ('object_bps', 'object_points', 'object_normals', 'object_family', 'object_name',
                'object_global_index')
    smp_keys = ('beta', 'direction', 'root_distance', 'translation', 'pose', 'rot6d',
                'distance_profile', 'grasp_type', 'target_direction', 'target_root_distance',
                'object_id')
    objs = {k: [] for k in obj_keys}
    smps = {k: [] for k in smp_keys}
    qual = {k: [] for k in QUALITY_KEYS + OPTIONAL_QUALITY}
    views = {k: [] for k in VIEW_KEYS}
    planes = []
    obj_index = []
    offset = 0
    for s in range(int(man['num_shards'])):
        path = shard_path(d, s)
        if not path.is_file():
            continue
        with np.load(path, allow_pickle=False) as z:
            if int(z['format_version']) != CORPUS_FORMAT_VERSION:
                raise ValueError(f'format_version: shard {path.name} has version '
                                 f'{int(z["format_version"])}, expected {CORPUS_FORMAT_VERSION}')
            if sig is not None and str(z['signature']) != sig:
                continue                                    # stale shard of another build
            for k in obj_keys:
                objs[k].append(z[k])
            for k in views:
                if k in z.files:
                    views[k].append(z[k])
            for k in smp_keys:
                smps[k].append(z[k])
            planes.append(z['object_plane'] if 'object_plane' in z.files
                          else np.full((int(z['object_family'].shape[0]), 4), np.nan, np.float32))
            n = int(z['grasp_type'].shape[0])
            for k in qual:                              # NaN where an older shard lacks one
                qual[k].append(z[f'quality_{k}'] if f'quality_{k}' in z.files
                               else np.full(n, np.nan, np.float32))
            obj_index.append(z['object_index'].astype(np.int64) + offset)
            offset += int(z['object_family'].shape[0])
    if not obj_index:
        raise ValueError(f'directory: {str(d)!r} holds no finished shard')
    views = {k: v for k, v in views.items() if len(v) == len(obj_index)}   # all shards or none
    cat = {k: np.concatenate(v) for k, v in {**objs, **smps, **views}.items()}
    return CorpusArrays(
        object_bps=cat['object_bps'], object_points=cat['object_points'],
        object_normals=cat['object_normals'], object_family=cat['object_family'],
        object_name=cat['object_name'], object_global_index=cat['object_global_index'],
        object_index=np.concatenate(obj_index), object_id=cat['object_id'],
        shape=cat['beta'], direction=cat['direction'], root_distance=cat['root_distance'],
        translation=cat['translation'], pose=cat['pose'], rot6d=cat['rot6d'],
        distance_profile=cat['distance_profile'],
        grasp_type=cat['grasp_type'].astype(np.int64),
        target_direction=cat['target_direction'],
        target_root_distance=cat['target_root_distance'],
        quality={k: np.concatenate(v) for k, v in qual.items()}, manifest=man,
        object_plane=np.concatenate(planes), **{k: cat.get(k) for k in VIEW_KEYS})


def corpus_object_mesh(corpus: CorpusArrays, row: int):
    """The mesh of the corpus' object ``row``, regenerated from its seed (the corpus stores only
    the cloud); None when the regenerated object is not the stored one (another code version)."""
    family = corpus.FAMILIES[int(corpus.object_family[row])]
    rng = np.random.default_rng(object_seed(int(corpus.manifest['seed']), int(corpus.object_global_index[row])))
    obj = sample_training_object(rng, family)
    return obj.mesh if obj.object_id == str(corpus.object_name[row]) else None
