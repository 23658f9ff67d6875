"""A recording that was never closed (the recorder killed) stays readable up to its last flush.

The crash is reproduced by copying the MCAP file as it stood while the writer was still open (what
a SIGKILL leaves on disk), cut at several points; `recover_bag` must keep every flushed message and
give a bag that both rosbags and mcap read, with a metadata.yaml whose counts match.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from dual_arm_scheduler.tools.bag import (BagError, BagTypes, BagWriter, QosOffer, check_readable,
                                          recover_bag)

REPO = Path(__file__).resolve().parents[2]
MSGS_SRC = REPO / 'src' / 'dual_arm_msgs'
TOPIC, TYPE = '/joint_states', 'sensor_msgs/msg/JointState'


def _joint_state_cdr(k: int) -> bytes:
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types[TYPE]
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    import numpy as np
    msg = JointState(header=Header(stamp=Time(sec=k, nanosec=0), frame_id=''), name=['a'],
                     position=np.array([float(k)]), velocity=np.array([], float),
                     effort=np.array([], float))
    return bytes(store.serialize_cdr(msg, TYPE))


def _crashed_bag(tmp_path: Path, flushed: int, unflushed: int) -> tuple[Path, BagTypes]:
    """A bag whose writer flushed after `flushed` messages, wrote `unflushed` more, then 'died'."""
    types = BagTypes([(MSGS_SRC, 'dual_arm_msgs')])
    live = tmp_path / 'live'
    writer = BagWriter(live, types)
    writer.add_topic(TOPIC, TYPE, [QosOffer('reliable', 'volatile', depth=10)])
    for k in range(flushed):
        writer.write(TOPIC, 1_000_000_000 + k, _joint_state_cdr(k))
        if k % 50 == 49:
            writer.flush()
    writer.flush()
    for k in range(flushed, flushed + unflushed):
        writer.write(TOPIC, 1_000_000_000 + k, _joint_state_cdr(k))
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    shutil.copy(live / 'live.mcap', crashed / 'crashed.mcap')   # what the disk holds at the kill
    writer.close()
    return crashed, types


def _read_counts(bag: Path) -> tuple[int, int, list[float]]:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        positions = [float(store.deserialize_cdr(raw, c.msgtype).position[0])
                     for c, _, raw in reader.messages()]
    with (bag / f'{bag.name}.mcap').open('rb') as f:
        by_mcap = sum(1 for _ in make_reader(f).iter_messages())
    return len(positions), by_mcap, positions


def test_a_killed_recording_keeps_every_flushed_message(tmp_path):
    bag, types = _crashed_bag(tmp_path, flushed=230, unflushed=17)
    with pytest.raises(BagError, match='recover'):
        check_readable(bag)
    report = recover_bag(bag, types)
    assert report.truncated
    assert report.counts == {TOPIC: 230}
    check_readable(bag)
    by_rosbags, by_mcap, positions = _read_counts(bag)
    assert by_rosbags == by_mcap == 230
    assert positions == [float(k) for k in range(230)]       # in order, none altered
    metadata = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert metadata['message_count'] == 230
    (topic,) = metadata['topics_with_message_count']
    assert topic['topic_metadata']['name'] == TOPIC and topic['message_count'] == 230
    assert topic['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    assert 'reliable' in str(topic['topic_metadata']['offered_qos_profiles']).lower()
    assert (bag / 'crashed.mcap.truncated').is_file()


@pytest.mark.parametrize('cut_bytes', [1, 7, 100, 2000])
def test_a_file_cut_anywhere_in_its_tail_recovers_the_complete_chunks(tmp_path, cut_bytes):
    bag, types = _crashed_bag(tmp_path, flushed=120, unflushed=0)
    path = bag / 'crashed.mcap'
    data = path.read_bytes()
    path.write_bytes(data[:len(data) - cut_bytes])             # the last chunk's tail is gone
    report = recover_bag(bag, types)
    by_rosbags, by_mcap, positions = _read_counts(bag)
    assert by_rosbags == by_mcap == report.counts[TOPIC]
    assert by_rosbags in (50, 100, 120)     # whole chunks (flushed at 50, 100, 120): none half-read
    assert positions == [float(k) for k in range(by_rosbags)]


def test_the_command_line_recovers_and_reports_bad_input_in_one_line(tmp_path):
    bag, _ = _crashed_bag(tmp_path, flushed=60, unflushed=3)
    run = [sys.executable, '-m', 'dual_arm_scheduler.tools.bag', 'recover']
    done = subprocess.run(run + [str(bag)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert '60 messages on 1 topics recovered (truncated tail dropped)' in done.stdout
    again = subprocess.run(run + [str(bag)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and 'nothing to recover' in again.stdout
    missing = subprocess.run(run + [str(tmp_path / 'nope')], capture_output=True, text=True, timeout=60)
    assert missing.returncode == 2
    assert missing.stderr.strip().count('\n') == 0 and 'not a bag directory' in missing.stderr
