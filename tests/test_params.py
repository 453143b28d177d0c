"""Parameters declared from the core's typed config; validation shared with the config build."""
import dataclasses
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')
yaml = pytest.importorskip('yaml')

from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from dcgrasp_ros import params as P  # noqa: E402
from dcgrasp_ros.core.common.config import setting  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


# A small config tree with the core's shape, for the generic behaviour.
@dataclass(frozen=True)
class _Inner:
    iterations: int = setting(10, low=0, high=99, description='Steps of the inner loop.')
    lr: float = 0.5
    weights: tuple = (1.0, 2.0)

    def __post_init__(self):
        if self.lr <= 0:
            raise ValueError(f'_Inner.lr={self.lr!r} is out of range; accepted: > 0')


@dataclass(frozen=True)
class _Outer:
    checkpoint: str | None = None
    flag: bool = True
    inner: _Inner = field(default_factory=_Inner)
    opaque: object = None


def test_specs_follow_the_dataclass_tree():
    specs = {s.name: s for s in P.config_specs(_Outer)}
    assert set(specs) == {'checkpoint', 'flag', 'inner.iterations', 'inner.lr', 'inner.weights'}
    assert specs['checkpoint'].type == ParameterType.PARAMETER_STRING
    assert specs['checkpoint'].none_if_empty and specs['checkpoint'].read_only
    assert specs['flag'].type == ParameterType.PARAMETER_BOOL
    assert specs['inner.iterations'].type == ParameterType.PARAMETER_INTEGER
    assert specs['inner.iterations'].description == 'Steps of the inner loop.'
    assert specs['inner.iterations'].range == (0, 99)
    assert specs['inner.lr'].type == ParameterType.PARAMETER_DOUBLE
    assert specs['inner.weights'].type == ParameterType.PARAMETER_DOUBLE_ARRAY


def test_build_settings_uses_the_config_constructors_for_validation():
    s = P.build_settings({'inner.iterations': 3, 'checkpoint': '', 'inner.weights': [3.0]},
                         config_cls=_Outer)
    assert s.pipeline.inner.iterations == 3 and s.pipeline.checkpoint is None
    assert s.pipeline.inner.weights == (3.0,) and s.num_samples == 8
    with pytest.raises(ValueError, match='lr'):
        P.build_settings({'inner.lr': -1.0}, config_cls=_Outer)
    with pytest.raises(ValueError, match='num_samples.*range'):
        P.build_settings({'num_samples': 0}, config_cls=_Outer)
    with pytest.raises(ValueError, match='qos.reliability'):
        P.build_settings({'qos.reliability': 'sometimes'}, config_cls=_Outer)
    with pytest.raises(ValueError, match='unknown parameter'):
        P.build_settings({'nope': 1}, config_cls=_Outer)
    with pytest.raises(ValueError, match='not an integer'):
        P.build_settings({'inner.iterations': 2.5}, config_cls=_Outer)
    with pytest.raises(ValueError, match=r'inner.iterations: 100 is out of range; accepted: integer in \[0, 99\]'):
        P.build_settings({'inner.iterations': 100}, config_cls=_Outer)


def test_real_pipeline_config_is_mirrored():
    from dcgrasp_ros.core.pipeline.grasp_pipeline import PipelineConfig
    from dcgrasp_ros.core.refinement.refine import RefinementConfig
    names = {s.name for s in P.all_specs()}
    for f in dataclasses.fields(RefinementConfig):
        assert f'refinement.{f.name}' in names or not f.init
    for required in ('checkpoint', 'hand_model', 'device', 'num_samples', 'max_cloud_points',
                     'max_cloud_age_s', 'queue_length', 'qos.reliability', 'qos.depth',
                     'refinement.iterations'):
        assert required in names
    assert any(n.startswith('guidance') for n in names) and 'ddim_steps' in names
    s = P.build_settings({})
    assert s.pipeline == PipelineConfig()
    assert all(spec.description for spec in P.all_specs())
    with pytest.raises(ValueError, match='iterations'):
        P.build_settings({'refinement.iterations': -1})


def _flatten(d, prefix=''):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[prefix + k] = v
    return out


def test_yaml_defaults_match_the_declared_defaults_and_types():
    doc = yaml.safe_load((REPO / 'config' / 'dcgrasp.yaml').read_text())
    values = _flatten(doc['dcgrasp']['ros__parameters'])
    specs = {s.name: s for s in P.all_specs()}
    assert set(values) <= set(specs), set(values) - set(specs)
    for name, value in values.items():
        spec = specs[name]
        if spec.type == ParameterType.PARAMETER_DOUBLE:
            assert isinstance(value, float), f'{name}: write {value} as a float literal'
        assert value == spec.default or (spec.sequence and list(value) == list(spec.default)), \
            f'{name}: yaml {value!r} != default {spec.default!r}; regenerate with ' \
            '`dcgrasp config --write`'
    P.build_settings(values)
    assert set(values) == set(specs), set(specs) - set(values)


def test_committed_generated_files_equal_the_generator_output(tmp_path):
    from dcgrasp_ros.commands.config import generated_files, stale_files
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    assert set(generated_files()) == {'config/dcgrasp.yaml', 'msg_schemas/grasp_request.schema.json'}
    assert stale_files(REPO) == [], 'regenerate with `dcgrasp config --write`'
    # an edit in one place only (here: a default in the YAML) is caught
    for rel, text in generated_files().items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    yaml_path = tmp_path / 'config' / 'dcgrasp.yaml'
    text = yaml_path.read_text()
    default = f'ddim_steps: {PipelineConfig().ddim_steps}\n'
    assert default in text
    yaml_path.write_text(text.replace(default, 'ddim_steps: 12\n'))
    assert stale_files(tmp_path) == ['config/dcgrasp.yaml']


def test_descriptors_carry_the_settings_ranges():
    from dcgrasp_ros.core.pipeline.config import PipelineConfig
    from dcgrasp_ros.core.refinement.config import RefinementConfig
    specs = {s.name: s for s in P.all_specs()}
    assert specs['ddim_steps'].range == (1, 1000)
    assert specs['refinement.sign_neighbours'].range == (1, 16)
    d = specs['refinement.lr'].descriptor()
    assert not d.floating_point_range and 'number > 0.0' in d.additional_constraints
    assert specs['qos.reliability'].choices == ('best_effort', 'reliable')
    assert specs['ddim_steps'].default == PipelineConfig().ddim_steps
    assert specs['refinement.tau_col'].default == RefinementConfig().tau_col
    with pytest.raises(ValueError, match=r'refinement.momentum: 1.0 is out of range; accepted: '
                                         r'number in \[0.0, 1.0\)'):
        P.build_settings({'refinement.momentum': 1.0})


@pytest.fixture(scope='module')
def param_node():
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='dcgrasp_ros_log_'))
    ctx = Context()
    rclpy.init(context=ctx, domain_id=210 + os.getpid() % 20)
    node = rclpy.create_node('param_test', context=ctx,
                             parameter_overrides=[Parameter('refinement.iterations', value=7)])
    changes = []
    guard = P.ParameterGuard(node, on_change=changes.append)
    yield node, guard, changes
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def test_guard_declares_with_descriptors_and_overrides(param_node):
    node, guard, _ = param_node
    assert guard.settings.pipeline.refinement.iterations == 7
    d = node.describe_parameter('num_samples')
    assert d.type == ParameterType.PARAMETER_INTEGER and d.description
    assert d.integer_range[0].from_value == 1 and d.integer_range[0].to_value == 64
    d = node.describe_parameter('max_cloud_age_s')
    assert d.type == ParameterType.PARAMETER_DOUBLE and d.floating_point_range
    assert node.describe_parameter('qos.reliability').read_only


def test_guard_refuses_invalid_values_with_a_reason_and_never_half_applies(param_node):
    node, guard, changes = param_node
    before = guard.settings
    r = node.set_parameters([Parameter('refinement.iterations', value=-3)])[0]
    assert not r.successful and 'iterations' in r.reason
    r = node.set_parameters([Parameter('refinement.lr', value=0.0)])[0]
    assert not r.successful and 'lr' in r.reason
    r = node.set_parameters([Parameter('num_samples', value='eight')])[0]
    assert not r.successful
    r = node.set_parameters([Parameter('device', value='cuda')])[0]
    assert not r.successful  # read-only: needs a restart
    r = node.set_parameters_atomically([Parameter('num_samples', value=5),
                                        Parameter('refinement.w_col', value=-1.0)])
    assert not r.successful and 'w_col' in r.reason
    assert guard.settings is before and not changes
    assert node.get_parameter('num_samples').value == before.num_samples
    r = node.set_parameters_atomically([Parameter('num_samples', value=5),
                                        Parameter('refinement.iterations', value=9)])
    assert r.successful
    assert guard.settings.num_samples == 5 and guard.settings.pipeline.refinement.iterations == 9
    assert changes and changes[-1] is guard.settings


def test_settings_to_yaml_dict_round_trips():
    s = P.build_settings({'refinement.iterations': 11})
    doc = P.settings_to_yaml_dict(s)
    values = _flatten(doc['dcgrasp']['ros__parameters'])
    assert P.build_settings(values) == s


def test_robot_hand_is_a_read_only_parameter_derived_from_the_pipeline_config(param_node):
    """robot_hand comes from PipelineConfig's declaration (no hand-written spec) and is fixed
    after start-up: the node creates the grasp/robot_* topics from it."""
    spec = {s.name: s for s in P.all_specs()}['robot_hand']
    assert spec.path == ('robot_hand',) and spec.default == 'none' and spec.read_only
    assert spec.type == ParameterType.PARAMETER_STRING and 'urdf' in spec.description.lower()
    assert P.build_settings({}).robot_hand == 'none'
    s = P.build_settings({'robot_hand': 'allegro_right'})
    assert s.robot_hand == s.pipeline.robot_hand == 'allegro_right'
    with pytest.raises(ValueError, match="robot_hand='no_such_hand'"):
        P.build_settings({'robot_hand': 'no_such_hand'})          # refused at start-up
    node, guard, _ = param_node
    assert node.describe_parameter('robot_hand').read_only
    r = node.set_parameters([Parameter('robot_hand', value='fourier_right')])[0]
    assert not r.successful and 'read-only' in r.reason
    assert guard.settings.robot_hand == 'none'
