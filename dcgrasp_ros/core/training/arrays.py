"""The training data in memory: a corpus adapted to tensors (`prepare_arrays`), the object-level
validation split, the normalisation statistics and the deterministic per-rank batches.

`synthetic_corpus` builds a small learnable corpus with the same array names (tests, smoke runs).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
import hashlib
import math
import os
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dcgrasp_ros.core.common.constants import BPS_SIZE, NUM_BETAS, NUM_JOINTS
from dcgrasp_ros.core.common.rotation import axis_angle_to_rot6d
from dcgrasp_ros.core.diffusion.model import DenoiserConfig
from dcgrasp_ros.core.geometry import farthest_point_indices

__all__ = ['SyntheticCorpus', 'synthetic_corpus', 'TrainingArrays', 'prepare_arrays', 'split_by_object',
           'Normalization', 'compute_normalization', 'ShardedBatches', 'gather_batch', 'corpus_value',
           'corpus_bps_params', 'corpus_bps_basis', 'view_choice', 'with_table_codes', 'STD_FLOOR']

STD_FLOOR = 1e-4
REQUIRED = ('shape', 'direction', 'root_distance', 'translation', 'object_id')
"""Per-sample arrays a corpus must have (besides ``bps`` and ``rot6d`` or ``pose``)."""


# --------------------------------------------------------------------------------------------
# A synthetic corpus
# --------------------------------------------------------------------------------------------
@dataclass
class SyntheticCorpus:
    """In-memory corpus with the array names of `core.data.corpus.CorpusArrays` (tests, smoke runs).

    Carries `rest_vertices` (N, S, 3) directly, so no hand model is needed.
    """

    bps: np.ndarray               # (M, 4096) per object
    bps_index: np.ndarray         # (N,) row of bps
    shape: np.ndarray             # (N, 10)
    rest_vertices: np.ndarray     # (N, S, 3) metres
    direction: np.ndarray         # (N, 3) unit
    root_distance: np.ndarray     # (N,) metres
    translation: np.ndarray       # (N, 3) metres
    pose: np.ndarray              # (N, 16, 3) axis-angle
    rot6d: np.ndarray             # (N, 16, 6)
    distance_profile: np.ndarray  # (N, k) metres
    object_id: np.ndarray         # (N,) int
    hand_model_id: str = 'synthetic-hand'
    version: str = 'synthetic-v1'


def synthetic_corpus(num_samples: int = 64, *, num_objects: int = 8, profile_size: int = 12,
                     num_vertices: int = 40, bps_size: int = BPS_SIZE, seed: int = 0) -> SyntheticCorpus:
    """A learnable toy corpus: targets are smooth functions of the conditions."""
    rng = np.random.default_rng(seed)
    N, M = num_samples, num_objects
    obj = np.arange(N) % M
    bps = rng.uniform(0.0, 0.1, (M, bps_size)).astype(np.float32)
    shape = rng.normal(0, 1, (N, NUM_BETAS)).astype(np.float32)
    template = rng.normal(0, 0.04, (num_vertices, 3))
    basis = rng.normal(0, 0.002, (NUM_BETAS, num_vertices, 3))
    rest = (template[None] + np.einsum('nb,bvk->nvk', shape, basis)).astype(np.float32)
    d = rng.normal(0, 1, (N, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(0.0, 0.06, N)
    trans = -d * (r[:, None] + 0.05) + 0.01 * bps[obj, :3]
    feats = np.concatenate([d, 20.0 * r[:, None], shape[:, :3], 10.0 * bps[obj, :2]], axis=1)  # (N, 9)
    w = rng.normal(0, 0.5, (feats.shape[1], NUM_JOINTS * 3))
    pose = 0.4 * np.tanh(feats @ w).reshape(N, NUM_JOINTS, 3)      # finger pose: smooth in the conditions
    pose[:, 0] = d * 1.0
    rot6d = axis_angle_to_rot6d(torch.from_numpy(pose)).numpy()
    prof = (r[:, None] * np.linspace(0.2, 1.5, profile_size)[None] + 0.005 * shape[:, :1]
            + 0.01 * bps[obj, 3:4])
    f32 = np.float32
    return SyntheticCorpus(bps=bps, bps_index=obj.astype(np.int64), shape=shape, rest_vertices=rest,
                           direction=d.astype(f32), root_distance=r.astype(f32), translation=trans.astype(f32),
                           pose=pose.astype(f32), rot6d=rot6d.astype(f32), distance_profile=prof.astype(f32),
                           object_id=obj.astype(np.int64))


# --------------------------------------------------------------------------------------------
# Reading a corpus-like object (attributes or dict keys)
# --------------------------------------------------------------------------------------------
def corpus_value(corpus, name: str, default=None):
    """``corpus.name`` or ``corpus[name]`` (CorpusArrays, SyntheticCorpus or a dict)."""
    if isinstance(corpus, dict):
        return corpus.get(name, default)
    return getattr(corpus, name, default)


def corpus_bps_basis(corpus) -> Tensor | None:
    """The corpus' BPS basis (B, 3) when it carries one."""
    b = corpus_value(corpus, 'bps_basis')
    return None if b is None else torch.as_tensor(np.asarray(b, np.float32))


def corpus_bps_params(corpus) -> dict:
    """The BPS settings the corpus was encoded with (radius, seed), for the checkpoint."""
    p = corpus_value(corpus, 'bps_params')
    if isinstance(p, dict):
        return dict(p)
    out = {}
    for k_src, k in (('bps_radius', 'radius'), ('bps_seed', 'seed')):
        v = corpus_value(corpus, k_src)
        if v is not None:
            out[k] = v.item() if hasattr(v, 'item') else v
    if 'seed' not in out and corpus_value(corpus, 'bps_basis') is None:
        from dcgrasp_ros.core.geometry.bps import DEFAULT_RADIUS
        out = {'radius': DEFAULT_RADIUS, 'seed': 0, 'assumed': True}
    return out


def with_table_codes(corpus, patch: dict):
    """``(corpus', count)``: a copy of a loaded corpus (``CorpusArrays``) whose objects that
    stand on a support plane (finite ``object_plane`` rows, corpus v3) have the BPS of their
    cloud plus a patch of the plane (``geometry.plane.table_patch`` with ``patch``'s
    ``radius_m`` and ``spacing_m``; the corpus' basis) and no
    single views (``object_view_valid`` False: their view codes show no table), and the count
    of such objects. Unchanged (count 0) for a corpus without planes."""
    from dataclasses import replace as replace_fields

    from dcgrasp_ros.core.geometry.bps import BasisPointSet
    from dcgrasp_ros.core.geometry.plane import table_patch
    planes = corpus_value(corpus, 'object_plane')
    if planes is None:
        return corpus, 0
    rows = np.nonzero(np.isfinite(np.asarray(planes, np.float64)).all(1))[0]
    if not len(rows):
        return corpus, 0
    basis = corpus_bps_basis(corpus)
    params = corpus_bps_params(corpus)
    bps_codes = np.array(corpus_value(corpus, 'object_bps'), np.float32, copy=True)
    enc = BasisPointSet.from_state_dict({'basis': basis}) if basis is not None else \
        BasisPointSet(bps_codes.shape[1], float(params.get('radius', 0.15)), int(params.get('seed', 0)))
    points = np.asarray(corpus_value(corpus, 'object_points'), np.float32)
    for r in rows:
        grid = table_patch(planes[r], float(patch['radius_m']), float(patch['spacing_m']))
        bps_codes[r] = enc.encode(np.concatenate([points[r], grid]))[0].numpy()
    changes = {'object_bps': bps_codes}
    valid = corpus_value(corpus, 'object_view_valid')
    if valid is not None:
        valid = np.array(valid, bool, copy=True)
        valid[rows] = False
        changes['object_view_valid'] = valid
    return replace_fields(corpus, **changes), int(len(rows))


def _sample_array(corpus, name: str, tail: tuple, n: int) -> np.ndarray:
    """The per-sample float array ``name`` of shape (n,) + tail, finite."""
    a = np.asarray(corpus_value(corpus, name), np.float32)
    if a.shape != (n,) + tail:
        raise ValueError(f'corpus {name}: shape {a.shape}: expected {(n,) + tail}')
    if not np.isfinite(a).all():
        raise ValueError(f'corpus {name}: non-finite values')
    return a


def _shapes(corpus) -> np.ndarray:
    """The required arrays are present; the shapes beta (N, 10), N >= 2."""
    for n in REQUIRED + ('bps',):
        if corpus_value(corpus, n) is None:
            raise ValueError(f'corpus: array {n!r} missing (need {REQUIRED + ("bps", "rot6d or pose")})')
    shape = np.asarray(corpus_value(corpus, 'shape'), np.float32)
    n = shape.shape[0]
    if shape.shape != (n, NUM_BETAS):
        raise ValueError(f'corpus shape: {shape.shape}: expected (N, {NUM_BETAS})')
    if n < 2:
        raise ValueError(f'corpus: {n} samples: expected at least 2')
    return shape


def _targets(corpus, n: int, predict_profile: bool) -> tuple[np.ndarray, int]:
    """Raw targets (N, X) = [D | gamma | theta_6d] (D only when predicted) and k."""
    translation = _sample_array(corpus, 'translation', (3,), n)
    rot6d = corpus_value(corpus, 'rot6d')
    if rot6d is None:
        rot6d = axis_angle_to_rot6d(torch.from_numpy(_sample_array(corpus, 'pose', (NUM_JOINTS, 3), n))).numpy()
    rot6d = np.asarray(rot6d, np.float32)
    if rot6d.shape != (n, NUM_JOINTS, 6):
        raise ValueError(f'corpus rot6d: shape {rot6d.shape}: expected ({n}, {NUM_JOINTS}, 6)')
    parts = []
    profile_size = 0
    dp = corpus_value(corpus, 'distance_profile')
    if predict_profile or dp is not None:
        if dp is None:
            raise ValueError("corpus: array 'distance_profile' missing (needed unless training the Baseline)")
        dp = np.asarray(dp, np.float32)
        if dp.ndim != 2 or dp.shape[0] != n:
            raise ValueError(f'corpus distance_profile: shape {dp.shape}: expected ({n}, k)')
        profile_size = dp.shape[1]
        if predict_profile:
            parts.append(dp)
    parts += [translation, rot6d.reshape(n, -1)]
    return np.concatenate(parts, axis=1), profile_size


def _bps_rows(corpus, n: int, bps_size: int) -> tuple[np.ndarray, np.ndarray]:
    """BPS codes (M, bps_size) and the row (N,) of each sample: the per-object codes of a
    corpus with ``object_bps`` and ``object_index`` (one row per object), else ``bps``."""
    obj_bps, obj_index = corpus_value(corpus, 'object_bps'), corpus_value(corpus, 'object_index')
    if obj_bps is not None and obj_index is not None and corpus_value(corpus, 'bps_index') is None:
        bps = np.asarray(obj_bps, np.float32)
        idx = np.asarray(obj_index).astype(np.int64).reshape(-1)
        if bps.ndim == 2 and bps.shape[1] == bps_size and idx.shape == (n,) \
                and 0 <= idx.min() and idx.max() < bps.shape[0]:
            return bps, idx
    bps = np.asarray(corpus_value(corpus, 'bps'), np.float32)
    if bps.ndim != 2 or bps.shape[1] != bps_size:
        raise ValueError(f'corpus bps: shape {bps.shape}: expected (N or M, {bps_size})')
    bps_index = corpus_value(corpus, 'bps_index')
    if bps_index is None and bps.shape[0] != n:
        bps_index = corpus_value(corpus, 'object_index')
    if bps_index is None:
        if bps.shape[0] != n:
            raise ValueError(f'corpus bps: {bps.shape[0]} rows for {n} samples and no bps_index/object_index')
        bps_index = np.arange(n)
    bps_index = np.asarray(bps_index).astype(np.int64).reshape(-1)
    if bps_index.shape != (n,) or bps_index.min() < 0 or bps_index.max() >= bps.shape[0]:
        raise ValueError(f'corpus bps_index: expected ({n},) ints in [0, {bps.shape[0]})')
    return bps, bps_index


def _rest_vertices(corpus, shape: np.ndarray, hand_model: str, cache_dir: Path | None):
    """Unique rest vertex sets (U, S, 3), the index (N,) into them, and the hand model id."""
    given = corpus_value(corpus, 'rest_vertices')
    if given is not None:
        given = np.asarray(given, np.float32)
        if given.ndim != 3 or given.shape[0] != shape.shape[0] or given.shape[2] != 3:
            raise ValueError(f'corpus rest_vertices: shape {given.shape}: expected ({shape.shape[0]}, S, 3)')
        _, first, inverse = np.unique(shape, axis=0, return_index=True, return_inverse=True)
        return given[first], inverse.reshape(-1), str(corpus_value(corpus, 'hand_model_id', 'unknown'))
    from dcgrasp_ros.core.hand.model import load_hand_model
    hand = load_hand_model(hand_model)
    corpus_hand = corpus_value(corpus, 'hand_model_id')
    if corpus_hand is not None and str(corpus_hand) != hand.hand_id:
        raise ValueError(f'corpus hand_model_id={corpus_hand!r}: expected {hand.hand_id!r} (the hand model '
                         f'{hand_model!r}); pass the hand model the corpus was synthesised with')
    uniq, inverse = np.unique(shape, axis=0, return_inverse=True)
    key = hashlib.sha1(uniq.astype(np.float32).tobytes() + hand.hand_id.encode()).hexdigest()[:16]
    cache = cache_dir / f'rest_vertices_{key}.npy' if cache_dir is not None else None
    if cache is not None and cache.is_file():
        rest = np.load(cache)
    else:
        with torch.no_grad():
            rest = torch.cat([hand.rest_vertices(torch.from_numpy(uniq[i:i + 4096]).float()).float()
                              for i in range(0, len(uniq), 4096)]).numpy()
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.save(cache, rest)
    return rest.astype(np.float32), inverse.reshape(-1), hand.hand_id


def _view_rows(corpus, bps: np.ndarray, bps_index: np.ndarray, n: int):
    """The corpus' single-view codes appended to the object codes: ``(bps' (M + M V, B),
    offset (M + M V, 3), view_rows (M, V))`` -- ``offset`` the translation of the code's
    cloud centre in the object frame (zero for the full clouds), ``view_rows[m, v]`` the row of
    view ``v`` of object row ``m`` (the object's own row for an invalid view); or
    ``(bps, zeros, None)`` when the corpus has no views (or its BPS rows are not per object:
    the view arrays are per row of ``bps``)."""
    codes = corpus_value(corpus, 'object_view_bps')
    zeros = np.zeros((bps.shape[0], 3), np.float32)
    M = bps.shape[0]
    if codes is None or np.shape(codes)[0] != M:
        return bps, zeros, None
    codes = np.asarray(codes, np.float32)
    centres = np.asarray(corpus_value(corpus, 'object_view_centre'), np.float32)
    valid = corpus_value(corpus, 'object_view_valid')
    V = codes.shape[1]
    if codes.shape != (M, V, bps.shape[1]) or centres.shape != (M, V, 3):
        raise ValueError(f'corpus object_view_bps {codes.shape} / object_view_centre {centres.shape}: '
                         f'expected ({M}, V, {bps.shape[1]}) / ({M}, V, 3)')
    valid = np.ones((M, V), bool) if valid is None else np.asarray(valid, bool).reshape(M, V)
    rows = M + np.arange(M * V).reshape(M, V)
    rows = np.where(valid, rows, np.arange(M)[:, None])
    return (np.concatenate([bps, codes.reshape(M * V, -1)]),
            np.concatenate([zeros, centres.reshape(M * V, 3)]), rows.astype(np.int64))


def _fill_model_config(cfg: DenoiserConfig, rest: np.ndarray, profile_size: int) -> DenoiserConfig:
    """``profile_size`` from the corpus; ``rest_vertex_ids`` by farthest-point sampling of the mean
    rest hand (from vertex 0, sorted) unless given."""
    if cfg.predict_profile and cfg.profile_size not in (0, profile_size):
        raise ValueError(f'model profile_size={cfg.profile_size}: the corpus has k={profile_size}')
    ids = cfg.rest_vertex_ids
    if ids is None:
        ids = sorted(int(i) for i in farthest_point_indices(rest.mean(0), cfg.num_rest_vertices, start=0))
    if max(ids) >= rest.shape[1]:
        raise ValueError(f'model rest_vertex_ids: max {max(ids)}: the hand has {rest.shape[1]} vertices')
    return replace(cfg, profile_size=profile_size if cfg.predict_profile else cfg.profile_size,
                   num_rest_vertices=len(ids), rest_vertex_ids=tuple(ids))


def _data_version(corpus) -> str:
    """What identifies the training data: its version, or format version + build signature."""
    manifest = corpus_value(corpus, 'manifest') or {}
    version = corpus_value(corpus, 'version') or corpus_value(corpus, 'data_version')
    if version is None and isinstance(manifest, dict) and manifest.get('signature'):
        version = f"corpus-v{manifest.get('format_version', '?')}-{manifest['signature']}"
    if version is None:
        version = corpus_value(corpus, 'format_version')
    return str(version) if version is not None else 'unknown'


@dataclass
class TrainingArrays:
    """Tensors the training loop reads (on the training device)."""

    bps: Tensor            # (M, 4096) metres, rows indexed by bps_index
    bps_index: Tensor      # (N,) long
    rest: Tensor           # (U, S', 3) metres, unique subsampled rest vertices
    rest_index: Tensor     # (N,) long
    direction: Tensor      # (N, 3)
    root_distance: Tensor  # (N,)
    target: Tensor         # (N, X) raw [D | gamma | theta_6d]
    object_id: Tensor      # (N,) long
    hand_model_id: str
    data_version: str
    rest_vertex_ids: tuple[int, ...]
    profile_size: int
    bps_offset: Tensor | None = None   # (M', 3) centre of each code's cloud in the object frame
    view_rows: Tensor | None = None    # (M, V) long: bps row of each object's single views
    translation_col: int = 0           # first column of gamma in ``target``

    def to(self, device) -> 'TrainingArrays':
        kw = {f.name: (getattr(self, f.name).to(device) if isinstance(getattr(self, f.name), Tensor)
                       else getattr(self, f.name)) for f in fields(self)}
        return TrainingArrays(**kw)

    @property
    def num_views(self) -> int:
        return 0 if self.view_rows is None else int(self.view_rows.shape[1])


def prepare_arrays(corpus, model_config: DenoiserConfig, *, hand_model: str = 'builtin',
                   cache_dir: str | os.PathLike | None = None) -> tuple[TrainingArrays, DenoiserConfig]:
    """Adapt a CorpusArrays-like object (attributes or dict keys) for training; returns the arrays
    and the model config with `profile_size` and `rest_vertex_ids` filled in."""
    shape = _shapes(corpus)
    n = shape.shape[0]
    direction = _sample_array(corpus, 'direction', (3,), n)
    root_distance = _sample_array(corpus, 'root_distance', (), n)
    target, profile_size = _targets(corpus, n, model_config.predict_profile)
    object_id = np.asarray(corpus_value(corpus, 'object_id')).astype(np.int64).reshape(-1)
    if object_id.shape != (n,):
        raise ValueError(f'corpus object_id: shape {object_id.shape}: expected ({n},)')
    bps, bps_index = _bps_rows(corpus, n, model_config.bps_size)
    bps, bps_offset, view_rows = _view_rows(corpus, bps, bps_index, n)
    rest_full, rest_index, hand_id = _rest_vertices(corpus, shape, hand_model,
                                                    Path(cache_dir) if cache_dir is not None else None)
    cfg = _fill_model_config(model_config, rest_full, profile_size)
    ids = list(cfg.rest_vertex_ids)
    t = torch.from_numpy
    arrays = TrainingArrays(
        bps=t(bps), bps_index=t(bps_index), rest=t(np.ascontiguousarray(rest_full[:, ids])),
        rest_index=t(rest_index.astype(np.int64)), direction=t(direction), root_distance=t(root_distance),
        target=t(np.ascontiguousarray(target)), object_id=t(object_id), hand_model_id=hand_id,
        data_version=_data_version(corpus), rest_vertex_ids=tuple(ids), profile_size=profile_size,
        bps_offset=t(bps_offset), view_rows=None if view_rows is None else t(view_rows),
        translation_col=profile_size if cfg.predict_profile else 0)
    return arrays, cfg


# --------------------------------------------------------------------------------------------
# Split, normalisation, batches
# --------------------------------------------------------------------------------------------
def split_by_object(object_id: Tensor, val_fraction: float, seed: int) -> tuple[Tensor, Tensor]:
    """(train_idx, val_idx): whole objects held out. At least one object each when possible."""
    objs = torch.unique(object_id)
    n_val = int(math.ceil(val_fraction * len(objs))) if val_fraction > 0 else 0
    n_val = min(n_val, len(objs) - 1)
    perm = objs[torch.randperm(len(objs), generator=torch.Generator().manual_seed(seed))]
    val_objs = perm[:n_val]
    is_val = torch.isin(object_id, val_objs)
    return torch.nonzero(~is_val).flatten(), torch.nonzero(is_val).flatten()


@dataclass
class Normalization:
    target_mean: Tensor   # (X,)
    target_std: Tensor    # (X,)
    cond: dict            # model.set_condition_stats kwargs

    def to(self, device) -> 'Normalization':
        return Normalization(self.target_mean.to(device), self.target_std.to(device), self.cond)


def compute_normalization(arrays: TrainingArrays, train_idx: Tensor) -> Normalization:
    tgt = arrays.target[train_idx].double()
    mean, std = tgt.mean(0), tgt.std(0, unbiased=False).clamp_min(STD_FLOOR)
    b = arrays.bps[torch.unique(arrays.bps_index[train_idx])].double()
    rest = arrays.rest[torch.unique(arrays.rest_index[train_idx])].double()
    rest_mean = rest.mean(0)
    rest_std = (rest - rest_mean).std(unbiased=False).clamp_min(STD_FLOOR) if len(rest) > 1 else torch.tensor(1.0)
    r = arrays.root_distance[train_idx].double()
    f = lambda x: x.float()  # noqa: E731
    return Normalization(target_mean=f(mean), target_std=f(std), cond=dict(
        bps_mean=f(b.mean(0)), bps_std=f(b.std(0, unbiased=False).clamp_min(1e-3)) if len(b) > 1
        else torch.ones(b.shape[1]), rest_mean=f(rest_mean), rest_std=f(rest_std),
        root_distance_mean=f(r.mean()), root_distance_std=f(r.std(unbiased=False).clamp_min(1e-3))))


def gather_batch(arrays: TrainingArrays, idx: Tensor, norm: Normalization, rows: Tensor | None = None):
    """Normalised targets x0 (B, X) and the conditions (bps, rest, d, r) of the samples ``idx``.

    ``rows`` (B,): the BPS rows to read (e.g. from :func:`view_choice`), default the samples'
    full clouds; the translation target is then relative to that code's cloud centre."""
    target = arrays.target[idx]
    if rows is None:
        rows = arrays.bps_index[idx]
    elif arrays.bps_offset is not None:
        c = arrays.translation_col
        target = target.clone()
        target[:, c:c + 3] -= arrays.bps_offset[rows]
    x0 = (target - norm.target_mean) / norm.target_std                    # (B, X)
    return (x0, arrays.bps[rows], arrays.rest[arrays.rest_index[idx]],
            arrays.direction[idx], arrays.root_distance[idx])


def view_choice(arrays: TrainingArrays, idx: Tensor, share: float, generator: torch.Generator) -> Tensor | None:
    """BPS rows (B,) for the samples ``idx``: with probability ``share`` one of the sample's
    object's single views (uniform), else its full cloud; None without views or at share 0."""
    if arrays.view_rows is None or share <= 0:
        return None
    dev = arrays.view_rows.device
    full = arrays.bps_index[idx]
    u = torch.rand(len(idx), generator=generator).to(dev)
    k = torch.randint(arrays.num_views, (len(idx),), generator=generator).to(dev)
    return torch.where(u < share, arrays.view_rows[full, k], full)


class ShardedBatches:
    """Deterministic per-rank batches: epoch e permutes the training indices with (seed, e); rank
    r reads positions r, r + W, ... (torch DistributedSampler's sharding, drop-last); batch s is
    positions [s b, (s+1) b) of the concatenated shards. A pure function of the step (resume)."""

    def __init__(self, indices: Tensor, batch: int, rank: int, world: int, seed: int):
        if len(indices) < world:
            raise ValueError(f'training split: {len(indices)} samples for {world} ranks')
        self.indices, self.batch, self.rank, self.world, self.seed = indices, batch, rank, world, seed
        self.shard_len = len(indices) // world
        self._cache: dict[int, Tensor] = {}

    def _shard(self, epoch: int) -> Tensor:
        if epoch not in self._cache:
            if len(self._cache) > 4:
                self._cache.clear()
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            perm = torch.randperm(len(self.indices), generator=g)[: self.shard_len * self.world]
            self._cache[epoch] = self.indices[perm[self.rank::self.world]]
        return self._cache[epoch]

    def __call__(self, step: int) -> Tensor:
        pos = torch.arange(step * self.batch, (step + 1) * self.batch)
        epochs, within = pos // self.shard_len, pos % self.shard_len
        out = torch.empty(self.batch, dtype=torch.long)
        for e in torch.unique(epochs).tolist():
            m = epochs == e
            out[m] = self._shard(e)[within[m]]
        return out
