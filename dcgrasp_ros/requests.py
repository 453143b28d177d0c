"""The ``grasp_request`` JSON: its schema (generated from :class:`GraspRequest`'s settings),
parsing into a validated :class:`GraspRequest`, and the JSON schemas' look-up.

The request schema ``msg_schemas/grasp_request.schema.json`` is written by
:func:`request_schema_text` (``dcgrasp config --write``) from the field metadata of
``core.pipeline.GraspRequest``, and a request is validated twice against that one source: by
the schema (readable messages for the JSON's shape) and by ``GraspRequest`` itself (the
non-finite and zero-length cases JSON schema cannot express). Re-exported by
:mod:`dcgrasp_ros.conversions`.
"""
from __future__ import annotations

import functools
import json
import re
from pathlib import Path
from typing import Mapping

import numpy as np

PACKAGE = 'dcgrasp_ros'
REQUEST_SCHEMA = 'grasp_request.schema.json'
RESULT_SCHEMA = 'grasp_result.schema.json'
NULLABLE = ('seed',)
"""Request fields whose JSON may be null (same as absent); the others are simply left out."""
NOTES = {'num_samples': "Default: the node's num_samples parameter.",
         'viewpoint': "Default: the node's viewpoint_mode / viewpoint parameters."}
"""What the node adds to a field's description (beyond the core's)."""

__all__ = ['RequestError', 'parse_request', 'parse_grasp_request', 'request_id_of', 'clip',
           'json_depth', 'MAX_REQUEST_BYTES', 'MAX_JSON_DEPTH', 'MAX_REQUEST_ID_CHARS',
           'MAX_ECHO_CHARS', 'request_schema',
           'request_schema_text', 'load_schema', 'schema_dirs', 'validate_result',
           'REQUEST_SCHEMA', 'RESULT_SCHEMA']


class RequestError(ValueError):
    """A request that cannot be served: ``request_id`` (best effort), ``code`` and the reason."""

    def __init__(self, message: str, request_id: str = '', code: str = 'invalid_request'):
        super().__init__(message)
        self.request_id = request_id
        self.code = code


# --------------------------------------------------------------------------- schemas

def schema_dirs() -> list[Path]:
    """Where msg_schemas/ is looked for, in order: package data, source tree, ament share."""
    here = Path(__file__).resolve().parent
    dirs = [here / 'msg_schemas', here.parent / 'msg_schemas']
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory(PACKAGE)) / 'msg_schemas')
    except Exception:  # not installed / no ament index: only the local copies
        pass
    return dirs


@functools.lru_cache(maxsize=None)
def load_schema(name: str) -> dict:
    """A schema by file name, e.g. ``'grasp_request.schema.json'``."""
    tried = []
    for d in schema_dirs():
        path = d / name
        tried.append(str(path))
        if path.is_file():
            return json.loads(path.read_text())
    raise FileNotFoundError(f'schema {name!r} not found; looked in: {", ".join(tried)}')


@functools.lru_cache(maxsize=None)
def _validator(name: str):
    import jsonschema
    schema = load_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def validate_result(result_dict: Mapping) -> None:
    """Raise jsonschema.ValidationError when a result dict violates the result schema."""
    _validator(RESULT_SCHEMA).validate(result_dict)


def _number_bounds(info) -> dict:
    out = {}
    if info.low is not None:
        out['exclusiveMinimum' if info.open_low else 'minimum'] = info.low
    if info.high is not None:
        out['exclusiveMaximum' if info.open_high else 'maximum'] = info.high
    return out


OTHER_FORMS = {'support_plane': (
    {'type': ['array', 'string'], 'items': {'type': 'number'}, 'minItems': 4, 'maxItems': 4,
     'pattern': '^auto$'},
    "[a, b, c, d], 4 finite numbers with (a, b, c) != 0, or 'auto'")}
"""JSON form and accepted values of the GraspRequest settings of kind 'other'."""


def _property(info) -> dict:
    """The JSON-schema property of one GraspRequest setting."""
    form, accepted = OTHER_FORMS.get(info.name, (None, info.accepted().removesuffix(' or None')))
    desc = ' '.join(p for p in (info.description, NOTES.get(info.name, ''),
                                f'Accepted: {accepted}.') if p)
    if form is not None:
        return {'description': desc, **form}
    if info.kind in ('int', 'float'):
        json_type = 'integer' if info.kind == 'int' else 'number'
        prop = {'description': desc,
                'type': [json_type, 'null'] if info.name in NULLABLE else json_type}
        return {**prop, **_number_bounds(info)}
    if info.kind == 'vector':
        return {'description': desc, 'type': 'array',
                'items': {'type': 'number', **_number_bounds(info)},
                'minItems': info.length, 'maxItems': info.length}
    if info.kind == 'str' and info.choices:
        return {'description': desc, 'type': 'string', 'enum': list(info.choices)}
    raise TypeError(f'GraspRequest.{info.name}: kind {info.kind!r} has no JSON form')


def request_schema() -> dict:
    """The ``grasp_request`` JSON schema, from GraspRequest's field metadata."""
    from dcgrasp_ros.core.common.config import settings_of
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    props = {'request_id': {'description': 'Caller-chosen identifier, echoed in the result: '
                                           f'1..{MAX_REQUEST_ID_CHARS} printable characters.',
                            'type': 'string', 'minLength': 1, 'maxLength': MAX_REQUEST_ID_CHARS}}
    props.update({info.name: _property(info) for info in settings_of(GraspRequest)})
    return {
        '$schema': 'https://json-schema.org/draft/2020-12/schema',
        '$id': f'https://dcgrasp-ros.invalid/msg_schemas/{REQUEST_SCHEMA}',
        'title': 'GraspRequest',
        'description': "A grasp request for the latest object cloud, sent as JSON in a "
                       "std_msgs/String on the node's `grasp_request` topic. Absent controls are "
                       "sampled by the model and reported in the result. Unknown fields are an "
                       "error. Generated from core.pipeline.GraspRequest by `dcgrasp config "
                       "--write`; do not edit.",
        'type': 'object',
        'additionalProperties': False,
        'required': ['request_id'],
        'properties': props,
    }


def request_schema_text() -> str:
    """``msg_schemas/grasp_request.schema.json`` as written to disk."""
    return json.dumps(request_schema(), indent=2) + '\n'


# --------------------------------------------------------------------------- parsing

MAX_REQUEST_BYTES = 64 * 1024
"""Default cap on a request's UTF-8 size, checked before json.loads (the node's
``max_request_bytes`` parameter)."""
MAX_JSON_DEPTH = 8
"""Deepest accepted nesting of arrays and objects (a valid request has 2: object, array);
checked before json.loads, so deep input never reaches its recursion."""
MAX_REQUEST_ID_CHARS = 128
"""A request_id is 1..128 printable characters."""
MAX_ECHO_CHARS = 200
"""Error messages quote at most this many characters of any piece of the caller's input."""
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"?', re.DOTALL)
_NOT_BRACKET = re.compile(r'[^\[\]{}]+')


def clip(text: str, limit: int = MAX_ECHO_CHARS) -> str:
    """``text`` cut to ``limit`` characters, saying how long it was."""
    text = str(text)
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} characters)'


def json_depth(text: str) -> int:
    """Deepest nesting of ``[`` / ``{`` in a JSON text (brackets inside strings ignored);
    linear time, no recursion, whatever the text."""
    brackets = _NOT_BRACKET.sub('', _STRING.sub('', text))
    if not brackets:
        return 0
    codes = np.frombuffer(brackets.encode('ascii'), dtype=np.uint8)   # (B,) bracket bytes
    steps = np.where((codes == ord('[')) | (codes == ord('{')), 1, -1)  # (B,) +1 open, -1 close
    return int(np.cumsum(steps).max())


def _extract_request_id(text: str) -> str:
    """Best-effort request_id from text that is not valid JSON (for the error result); looks at
    the first 4 KiB only and returns at most MAX_REQUEST_ID_CHARS characters."""
    m = re.search(r'"request_id"\s*:\s*"((?:[^"\\]|\\.){0,256})"', text[:4096])
    if not m:
        return ''
    try:
        found = json.loads(f'"{m.group(1)}"')
    except ValueError:
        found = m.group(1)
    return found[:MAX_REQUEST_ID_CHARS]


def _schema_message(error, schema: Mapping) -> str:
    """One readable line per jsonschema error: the field, what was wrong, what is accepted
    (the caller's values quoted clipped)."""
    path = [clip(p, 40) for p in map(str, error.absolute_path)]
    props = schema.get('properties', {})
    if error.validator == 'required':
        missing = error.message.split("'")[1] if "'" in error.message else error.message
        return f"field '{missing}' is required ({props.get(missing, {}).get('description', '')})"
    if error.validator == 'additionalProperties':
        extra = sorted(set(error.instance) - set(props)) if isinstance(error.instance, dict) else []
        return (f"unknown field(s) {clip(', '.join(repr(e) for e in extra))}; accepted fields: "
                f"{', '.join(props)}")
    field = path[0] if path else '(request)'
    where = field + ''.join(f'[{p}]' for p in path[1:])
    hint = props.get(field, {}).get('description', '')
    return f"field '{where}': {clip(error.message)}" + (f' (expected: {hint})' if hint else '')


def _check_text(text, max_bytes: int) -> None:
    """Size and nesting caps, before any JSON parsing (cheap for any input)."""
    if not isinstance(text, str):
        raise RequestError(f'request: expected a JSON text, got {type(text).__name__}')
    size = len(text) if len(text) > max_bytes else len(text.encode('utf-8', 'surrogatepass'))
    if size > max_bytes:
        raise RequestError(f'request: {size} bytes is too large; at most {max_bytes} bytes of '
                           'JSON are accepted (max_request_bytes)', _extract_request_id(text),
                           'invalid_request')
    depth = json_depth(text)
    if depth > MAX_JSON_DEPTH:
        raise RequestError(f'request: JSON nested {depth} levels deep; at most {MAX_JSON_DEPTH} '
                           'levels are accepted (a request is an object of numbers and arrays)',
                           _extract_request_id(text), 'invalid_request')


def _check_request_id(obj: dict) -> str:
    """The request's request_id: 1..128 printable characters; RequestError otherwise."""
    if 'request_id' not in obj:
        raise RequestError("field 'request_id' is required (a caller-chosen identifier, echoed "
                           'in the result)')
    rid = obj['request_id']
    if not isinstance(rid, str):
        raise RequestError(f"field 'request_id': expected a string, got {type(rid).__name__} "
                           f'{clip(json.dumps(rid), 60)}')
    if not rid or len(rid) > MAX_REQUEST_ID_CHARS or not rid.isprintable():
        raise RequestError(
            f"field 'request_id': must be 1..{MAX_REQUEST_ID_CHARS} printable characters, got "
            f'{len(rid)} characters: {clip(json.dumps(rid), 60)}',
            rid[:MAX_REQUEST_ID_CHARS])
    return rid


def _check_lengths(obj: dict, request_id: str) -> None:
    """Over-long arrays are refused before the schema walks (and quotes) every item."""
    for name, prop in load_schema(REQUEST_SCHEMA)['properties'].items():
        value = obj.get(name)
        if isinstance(value, list) and len(value) > prop.get('maxItems', len(value)):
            raise RequestError(f"field '{name}': {len(value)} items; accepted: exactly "
                               f"{prop['maxItems']} numbers ({prop.get('description', '')})",
                               request_id)


def _request_object(text, max_bytes: int = MAX_REQUEST_BYTES) -> tuple[dict, str]:
    """The request's JSON object and its request_id; RequestError for anything else."""
    _check_text(text, max_bytes)
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise RequestError(
            f'request is not valid JSON ({clip(exc)}); send an object such as '
            '{"request_id": "r1", "direction": [0, 0, -1], "root_distance": 0.08}',
            _extract_request_id(text), 'invalid_json') from None
    if not isinstance(obj, dict):
        raise RequestError(f'request must be a JSON object, got {type(obj).__name__}')
    request_id = _check_request_id(obj)
    _check_lengths(obj, request_id)
    errors = sorted(_validator(REQUEST_SCHEMA).iter_errors(obj),
                    key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        schema = load_schema(REQUEST_SCHEMA)
        msgs = [_schema_message(e, schema) for e in errors[:4]]
        raise RequestError('invalid request: ' + '; '.join(msgs), request_id)
    return obj, request_id


def parse_grasp_request(text: str, default_num_samples: int = 8,
                        max_bytes: int = MAX_REQUEST_BYTES):
    """(request_id, validated ``GraspRequest``) of a ``grasp_request`` JSON text.

    The text is refused before parsing when over ``max_bytes`` (UTF-8) or nested deeper than
    :data:`MAX_JSON_DEPTH`. Raises :class:`RequestError` naming the field (``code``
    ``invalid_json`` or ``invalid_request``; ``request`` for whole-text problems), with the
    best-effort request_id; messages quote at most :data:`MAX_ECHO_CHARS` characters of input.
    """
    from dcgrasp_ros.core.pipeline.config import GraspRequest
    obj, request_id = _request_object(text, max_bytes)
    controls = {k: v for k, v in obj.items() if k != 'request_id'}
    controls.setdefault('num_samples', default_num_samples)
    try:
        return request_id, GraspRequest(**controls)
    except ValueError as exc:
        m = re.match(r'GraspRequest\.(\w+)', str(exc))
        field = m.group(1) if m else '(request)'
        raise RequestError(f"field '{field}': {clip(exc, 400)}", request_id) from None


def request_id_of(text) -> str:
    """Best-effort request_id of a request text without validating it (for answers that do
    not parse it, e.g. ``busy`` or ``shutting_down`` before intake): at most 128 characters."""
    return _extract_request_id(text) if isinstance(text, str) else ''


def parse_request(text: str, default_num_samples: int = 8) -> dict:
    """Validate a ``grasp_request`` JSON text; return its controls, converted.

    Returns ``{'request_id', 'direction' (3,) unit or None, 'root_distance' float or None,
    'shape' (10,) or None, 'num_samples' int, 'seed' int or None}``.
    Raises :class:`RequestError` as :func:`parse_grasp_request` does.
    """
    request_id, req = parse_grasp_request(text, default_num_samples)
    return {'request_id': request_id, 'direction': req.direction,
            'root_distance': req.root_distance, 'shape': req.shape,
            'num_samples': req.num_samples, 'seed': req.seed}
