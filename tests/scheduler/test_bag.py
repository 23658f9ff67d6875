"""rosbag2 writing without ROS: interface registration, QoS adaptation, MCAP bags read back twice."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from dual_arm_scheduler.tools.bag import (BagTypes, BagWriter, QosOffer, adapted_subscription_qos,
                                    interface_definitions, make_typestore, matches_every_offer,
                                    mcap_ros2_schema, qualify_types)

REPO = Path(__file__).resolve().parents[2]
MSGS_SRC = REPO / 'src' / 'dual_arm_msgs'                 # same msg/ srv/ action/ layout as share/
MSGS_INSTALLED = REPO / 'install' / 'dual_arm_msgs' / 'share' / 'dual_arm_msgs'
LATCHED = QosOffer('reliable', 'transient_local', depth=1)
VOLATILE = QosOffer('reliable', 'volatile')
BEST_EFFORT = QosOffer('best_effort', 'volatile', depth=5)
FEEDBACK = '/executor/execute_joint_action/_action/feedback'
FEEDBACK_TYPE = 'dual_arm_msgs/action/ExecuteJointAction_FeedbackMessage'


@pytest.fixture(scope='module')
def typestore():
    return make_typestore([(MSGS_SRC, 'dual_arm_msgs')])


@pytest.fixture(scope='module')
def bag_types():
    return BagTypes([(MSGS_SRC, 'dual_arm_msgs')])


def test_relative_types_are_qualified_as_ros_resolves_them():
    text = ('Schedule executed  # the steps\nJointAction[] steps\nJointAction[3] fixed\n'
            'int32 IDLE=-1\nstring<=8 name\nHeader header\ngeometry_msgs/Pose pose\nuint32[] ids\n')
    assert qualify_types(text, 'pkg').splitlines() == [
        'pkg/msg/Schedule executed  # the steps', 'pkg/msg/JointAction[] steps',
        'pkg/msg/JointAction[3] fixed', 'int32 IDLE=-1', 'string<=8 name', 'std_msgs/msg/Header header',
        'geometry_msgs/Pose pose', 'uint32[] ids']


def test_every_interface_and_the_action_derived_types_are_registered(typestore):
    defs = interface_definitions(MSGS_SRC, 'dual_arm_msgs')
    for name in ('msg/WorkspaceState', 'srv/PredictCosts_Request', 'srv/LoadScenario_Response',
                 'action/Rearrange_Goal', 'action/Rearrange_FeedbackMessage',
                 'action/ExecuteJointAction_FeedbackMessage', 'action/ExecuteJointAction_SendGoal_Request',
                 'action/Rearrange_GetResult_Response'):
        assert f'dual_arm_msgs/{name}' in defs and f'dual_arm_msgs/{name}' in typestore.types
    fields = dict(typestore.get_msgdef('dual_arm_msgs/action/Rearrange_Result').fields)
    assert fields['executed'][1] == 'dual_arm_msgs/msg/Schedule'      # not .../action/Schedule
    feedback = dict(typestore.get_msgdef('dual_arm_msgs/action/Rearrange_FeedbackMessage').fields)
    assert feedback['goal_id'][1] == 'unique_identifier_msgs/msg/UUID'
    assert typestore.get_msgdef('dual_arm_msgs/msg/JointAction').cls.IDLE == -1


@pytest.mark.skipif(not MSGS_INSTALLED.is_dir(), reason='needs the built dual_arm_msgs (rosidl hashes)')
def test_type_hashes_equal_what_rosidl_generated(typestore):
    """Same RIHS01 hash as the real build: a ROS install recognises the bag's types as its own."""
    checked = 0
    for path in MSGS_INSTALLED.glob('*/*.json'):
        for entry in json.loads(path.read_text())['type_hashes']:
            name = entry['type_name']
            if name in typestore.types and name.startswith('dual_arm_msgs/'):
                assert typestore.hash_rihs01(name) == entry['hash_string'], name
                checked += 1
    assert checked >= 20


def test_missing_share_dir_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match='does not exist'):
        interface_definitions(tmp_path / 'nope', 'x_msgs')
    with pytest.raises(ValueError, match='no .msg, .srv or .action files'):
        interface_definitions(tmp_path, 'x_msgs')
    (tmp_path / 'srv').mkdir()
    (tmp_path / 'srv' / 'Bad.srv').write_text('int32 a\n')
    with pytest.raises(ValueError, match='Bad.srv: expected 2 sections'):
        interface_definitions(tmp_path, 'x_msgs')


@pytest.mark.parametrize('offers, expected', [
    ([LATCHED], ('reliable', 'transient_local', 100)),
    ([LATCHED, VOLATILE], ('reliable', 'volatile', 100)),
    ([VOLATILE, BEST_EFFORT], ('best_effort', 'volatile', 100)),
    ([QosOffer('reliable', 'transient_local', depth=500)], ('reliable', 'transient_local', 500)),
    ([], ('reliable', 'volatile', 100)),
])
def test_subscription_qos_matches_every_offer(offers, expected):
    asked = adapted_subscription_qos(offers)
    assert (asked.reliability, asked.durability, asked.depth) == expected
    assert matches_every_offer(asked, offers)


def test_a_new_offer_that_the_subscription_does_not_match_is_detected():
    latched = adapted_subscription_qos([LATCHED])
    assert matches_every_offer(latched, [LATCHED])
    assert not matches_every_offer(latched, [LATCHED, VOLATILE])        # volatile: never matched
    assert not matches_every_offer(adapted_subscription_qos([VOLATILE]), [BEST_EFFORT])
    assert matches_every_offer(adapted_subscription_qos([BEST_EFFORT]), [VOLATILE, LATCHED])


def _workspace_state(typestore, n_tasks: int, stamp_s: int):
    def cls(name):
        return typestore.get_msgdef(name).cls

    Time, Header = cls('builtin_interfaces/msg/Time'), cls('std_msgs/msg/Header')
    Point, Quaternion = cls('geometry_msgs/msg/Point'), cls('geometry_msgs/msg/Quaternion')
    Pose, Vector3 = cls('geometry_msgs/msg/Pose'), cls('geometry_msgs/msg/Vector3')
    ObjectTask, ArmState = cls('dual_arm_msgs/msg/ObjectTask'), cls('dual_arm_msgs/msg/ArmState')
    WorkspaceState = cls('dual_arm_msgs/msg/WorkspaceState')
    pose = Pose(position=Point(x=0.1, y=0.2, z=0.025), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
    tasks = [ObjectTask(id=10 + k, pick_pose=pose, place_pose=pose,
                        size=Vector3(x=0.05, y=0.05, z=0.05), status=k % 3) for k in range(n_tasks)]
    arms = [ArmState(name=name, joint_names=[f'{name}_joint{j}' for j in range(1, 7)],
                     positions=np.linspace(-1, 1, 6), ee_pose=pose, holding=-1, location=-1)
            for name in ('left', 'right')]
    return WorkspaceState(header=Header(stamp=Time(sec=stamp_s, nanosec=0), frame_id='world'),
                          tasks=tasks, arms=arms)


def read_mcap(path: Path) -> list:
    """(schema, channel, decoded message) of every message, decoded by mcap-ros2-support alone."""
    from mcap.reader import make_reader
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory
    factory, decoders, out = DecoderFactory(), {}, []
    with open(next(path.glob('*.mcap')), 'rb') as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.id not in decoders:
                name, text = mcap_ros2_schema(schema.name, schema.data.decode())
                renamed = Schema(id=schema.id, name=name, encoding=schema.encoding, data=text.encode())
                decoders[schema.id] = factory.decoder_for(channel.message_encoding, renamed)
            out.append((schema, channel, decoders[schema.id](message.data)))
    return out


def test_mcap_schema_renaming_keeps_layout_and_field_names():
    name, text = mcap_ros2_schema('p/action/A_FeedbackMessage',
                                  'int32 PATH_TOLERANCE=-4\nA_Feedback feedback  # A_B\n'
                                  '===\nMSG: p/action/A_Feedback\nstring phase_name\n')
    assert name == 'p/action/AFeedbackMessage'
    assert text.splitlines() == ['int32 PATH_TOLERANCE=-4', 'AFeedback feedback  # A_B', '===',
                                 'MSG: p/action/AFeedback', 'string phase_name']


def _feedback(typestore, k: int):
    UUID = typestore.get_msgdef('unique_identifier_msgs/msg/UUID').cls
    Feedback = typestore.get_msgdef('dual_arm_msgs/action/ExecuteJointAction_Feedback').cls
    Message = typestore.get_msgdef(FEEDBACK_TYPE).cls
    return Message(goal_id=UUID(uuid=np.arange(k, k + 16, dtype=np.uint8)),
                   feedback=Feedback(phase=('transit', 'grasp', 'transfer')[k], progress=0.25 * k))


def test_bag_is_read_back_by_rosbags_and_by_mcap(tmp_path, typestore, bag_types):
    from rosbags.highlevel import AnyReader

    path = tmp_path / 'bag'
    bag = BagWriter(path, bag_types)
    bag.add_topic('/workspace/state', 'dual_arm_msgs/msg/WorkspaceState', [LATCHED])
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState', [VOLATILE])
    bag.add_topic(FEEDBACK, FEEDBACK_TYPE, [VOLATILE])
    for k in range(5):
        cdr = typestore.serialize_cdr(_workspace_state(typestore, k + 1, k), 'dual_arm_msgs/msg/WorkspaceState')
        bag.write('/workspace/state', 1_000 + k, cdr)
    for k in range(3):
        bag.write(FEEDBACK, 2_000 + k, typestore.serialize_cdr(_feedback(typestore, k), FEEDBACK_TYPE))
    bag.close()
    bag.close()                                    # idempotent
    with pytest.raises(ValueError, match='is closed'):
        bag.write('/workspace/state', 9, b'')
    assert bag.counts == {'/workspace/state': 5, '/joint_states': 0, FEEDBACK: 3}

    with AnyReader([path]) as reader:             # types from the bag itself, not our typestore
        got = [(c.topic, t, reader.deserialize(raw, c.msgtype))
               for c, t, raw in reader.messages()]
    states = [m for topic, _, m in got if topic == '/workspace/state']
    assert [len(m.tasks) for m in states] == [1, 2, 3, 4, 5]
    assert [t for _, t, _ in got] == [1000, 1001, 1002, 1003, 1004, 2000, 2001, 2002]
    assert states[4].tasks[4].id == 14 and states[4].arms[1].joint_names[5] == 'right_joint6'
    feedback = [m for topic, _, m in got if topic == FEEDBACK]
    assert [m.feedback.phase for m in feedback] == ['transit', 'grasp', 'transfer']
    assert list(feedback[2].goal_id.uuid) == list(range(2, 18))

    decoded = read_mcap(path)
    assert len(decoded) == 8
    schema, channel, msg = decoded[2]
    assert schema.name == 'dual_arm_msgs/msg/WorkspaceState' and channel.topic == '/workspace/state'
    assert [t.id for t in msg.tasks] == [10, 11, 12] and msg.header.stamp.sec == 2
    schema, channel, msg = decoded[7]
    assert schema.name == FEEDBACK_TYPE and channel.topic == FEEDBACK
    assert msg.feedback.phase == 'transfer' and msg.feedback.progress == pytest.approx(0.5)
    assert list(msg.goal_id.uuid) == list(range(2, 18))

    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap' and info['message_count'] == 8
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    state = topics['/workspace/state']
    assert state['message_count'] == 5
    assert state['topic_metadata']['type_description_hash'] == typestore.hash_rihs01(
        'dual_arm_msgs/msg/WorkspaceState')
    assert topics[FEEDBACK]['topic_metadata']['type_description_hash'] == typestore.hash_rihs01(
        FEEDBACK_TYPE)
    (offered,) = state['topic_metadata']['offered_qos_profiles']
    assert (offered['reliability'], offered['durability'], offered['depth']) == ('reliable', 'transient_local', 1)
    assert offered['deadline'] == {'sec': 9223372036, 'nsec': 854775807}    # rmw's "infinite"


def test_bag_refuses_an_existing_path_and_unknown_types(tmp_path, bag_types):
    (tmp_path / 'old').mkdir()
    with pytest.raises(ValueError, match='exists already'):
        BagWriter(tmp_path / 'old', bag_types)
    bag = BagWriter(tmp_path / 'new', bag_types)
    with pytest.raises(ValueError, match='not_msgs/msg/Nope of topic /x is not in the typestore'):
        bag.add_topic('/x', 'not_msgs/msg/Nope')
    bag.close()
