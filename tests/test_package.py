"""Install layout: what `ros2 run dcgrasp_ros grasp_node` and share-directory look-ups need."""
import os
from pathlib import Path

import pytest

ament_index_python = pytest.importorskip('ament_index_python')

REPO = Path(__file__).resolve().parents[1]


def test_grasp_node_is_where_ros2_run_looks():
    prefix = ament_index_python.get_package_prefix('dcgrasp_ros')
    for exe in ('grasp_node', 'grasp_client'):
        path = Path(prefix) / 'lib' / 'dcgrasp_ros' / exe
        assert path.is_file(), f'{path} missing: run `pip install .` (scripts/test.sh does)'
        assert os.access(path, os.X_OK), f'{path} is not executable'


def test_share_directory_holds_package_config_and_schemas():
    share = Path(ament_index_python.get_package_share_directory('dcgrasp_ros'))
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'dcgrasp.yaml').is_file()
    assert (share / 'msg_schemas' / 'grasp_request.schema.json').is_file()
    assert (share / 'msg_schemas' / 'grasp_result.schema.json').is_file()


def test_package_xml_declares_runtime_dependencies():
    text = (REPO / 'package.xml').read_text()
    for dep in ('rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'visualization_msgs',
                'python3-numpy', 'python3-torch'):
        assert f'<exec_depend>{dep}</exec_depend>' in text, dep
    assert '<build_type>ament_python</build_type>' in text


def test_setup_cfg_installs_scripts_under_lib_package():
    text = (REPO / 'setup.cfg').read_text()
    assert 'install_scripts=$base/lib/dcgrasp_ros' in text
