"""rosbag2 (MCAP, metadata version 9) writing through the `rosbags` library, without ROS.

The recorder node hands over serialized CDR exactly as it came off the wire; this module owns the
bag: a Jazzy typestore with every interface of an interface package registered from its installed
`.msg` / `.srv` / `.action` files (including the types ROS derives from a service or action:
`Name_Request`, `Name_Goal`, `Name_FeedbackMessage`, ...), one connection per topic with the QoS
profiles its publishers offered (so `ros2 bag play` can offer the same, latched topics included),
and a clean close. It also decides the QoS a recorder subscribes with from those offers, the way
rosbag2 adapts its request.

A recording that was never closed (the recorder killed) stays readable up to its last flush:
`BagWriter.flush` ends the pending MCAP chunk and pushes it to the file (the recorder calls it on a
period), and `recover_bag` (`dual-arm-bag recover BAG`, what `ros2 bag reindex` is for rosbag2)
rewrites every complete record of the MCAP into a finished bag with its metadata.yaml.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.store import Typestore

PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                        'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
_FIELD = re.compile(r'^(\s*)([A-Za-z][\w/]*)((?:<=\d+)?(?:\[[^\]]*\])?)(\s+.*)$')
_ACTION_DERIVED = {
    'SendGoal_Request': 'unique_identifier_msgs/msg/UUID goal_id\n{pkg}/action/{name}_Goal goal\n',
    'SendGoal_Response': 'bool accepted\nbuiltin_interfaces/msg/Time stamp\n',
    'GetResult_Request': 'unique_identifier_msgs/msg/UUID goal_id\n',
    'GetResult_Response': 'int8 status\n{pkg}/action/{name}_Result result\n',
    'FeedbackMessage': 'unique_identifier_msgs/msg/UUID goal_id\n{pkg}/action/{name}_Feedback feedback\n',
}
INFINITE_NS = 9223372036854775807   # rmw's "infinite" duration, as rosbag2 writes it


def qualify_types(text: str, package: str) -> str:
    """Make package-relative field types absolute (`Schedule` -> `pkg/msg/Schedule`).

    Inside a .srv or .action file a bare type name means `<package>/msg/<Name>`; rosbags would
    otherwise resolve it next to the derived type (`pkg/action/Schedule`). `Header` alone is
    std_msgs' (ROS 1 heritage), constants and primitives stay as they are.
    """
    out = []
    for line in text.splitlines():
        m = _FIELD.match(line)
        if m and '/' not in m.group(2) and m.group(2) not in PRIMITIVES:
            base = 'std_msgs/msg/Header' if m.group(2) == 'Header' else f'{package}/msg/{m.group(2)}'
            line = f'{m.group(1)}{base}{m.group(3)}{m.group(4)}'
        out.append(line)
    return '\n'.join(out) + '\n'


def _sections(text: str, expected: int, path: Path) -> list[str]:
    parts = re.split(r'^---\s*$', text, flags=re.MULTILINE)
    if len(parts) != expected:
        raise ValueError(f'{path}: expected {expected} sections separated by ---, found {len(parts)}')
    return parts


def interface_definitions(share_dir: Path | str, package: str) -> dict[str, str]:
    """Message definitions {type name: msg text} of every interface under `share_dir`.

    share_dir is the package's installed share directory (holding msg/, srv/, action/).
    """
    share = Path(share_dir)
    if not share.is_dir():
        raise ValueError(f'interface package share directory {share} does not exist')
    defs: dict[str, str] = {}
    for path in sorted((share / 'msg').glob('*.msg')):
        defs[f'{package}/msg/{path.stem}'] = qualify_types(path.read_text(), package)
    for path in sorted((share / 'srv').glob('*.srv')):
        request, response = _sections(path.read_text(), 2, path)
        defs[f'{package}/srv/{path.stem}_Request'] = qualify_types(request, package)
        defs[f'{package}/srv/{path.stem}_Response'] = qualify_types(response, package)
    for path in sorted((share / 'action').glob('*.action')):
        for part, text in zip(('Goal', 'Result', 'Feedback'), _sections(path.read_text(), 3, path)):
            defs[f'{package}/action/{path.stem}_{part}'] = qualify_types(text, package)
        for suffix, template in _ACTION_DERIVED.items():
            defs[f'{package}/action/{path.stem}_{suffix}'] = template.format(pkg=package, name=path.stem)
    if not defs:
        raise ValueError(f'no .msg, .srv or .action files under {share}')
    return defs


def _jazzy_with(definitions: dict[str, str]) -> Typestore:
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in definitions.items():
        # one type per text; keyed by our name (rosbags rewrites 'pkg/srv/X' to 'pkg/srv/msg/X')
        (parsed,) = get_types_from_msg(text, name).values()
        types[name] = parsed
    store.register(types)
    return store


def _all_definitions(packages: Iterable[tuple[Path | str, str]]) -> dict[str, str]:
    defs: dict[str, str] = {}
    for share_dir, package in packages:
        defs.update(interface_definitions(share_dir, package))
    return defs


def make_typestore(packages: Iterable[tuple[Path | str, str]] = ()) -> Typestore:
    """ROS 2 Jazzy's typestore plus every interface of the given (share_dir, package) pairs."""
    return _jazzy_with(_all_definitions(packages))


def as_msg_name(msgtype: str) -> str:
    """'pkg/action/X' or 'pkg/srv/X' -> 'pkg/msg/X' (how concatenated definitions name them)."""
    package, _, name = msgtype.split('/')
    return f'{package}/msg/{name}'


class BagTypes:
    """The types a bag can hold: a typestore to (de)serialize with, and their stored definitions.

    A topic's definition is stored as ROS 2 concatenated .msg text (what MCAP readers decode
    with), its RIHS01 hash is the real type's (equal to rosidl's). rosbags can only write that
    text for `pkg/msg/...` types, so action- and service-derived types (`Name_FeedbackMessage`,
    ...) are written from a second typestore that has them under msg names, then renamed back:
    each block headed `MSG: pkg/action/Name_Feedback`, and referred to by its bare name
    (`Name_Feedback feedback`), which both rosbags (relative to the containing `pkg/action/`
    type, so the hash check passes) and mcap-ros2-support (relative to the package; it rejects
    three-part names) resolve to that block.
    """

    def __init__(self, packages: Iterable[tuple[Path | str, str]] = ()) -> None:
        defs = _all_definitions(packages)
        self.typestore = _jazzy_with(defs)
        renamed = {name: text for name, text in defs.items() if '/msg/' in name}
        self._derived = sorted(name for name in defs if '/msg/' not in name)
        for name in self._derived:
            package = name.split('/')[0]
            renamed[as_msg_name(name)] = re.sub(rf'\b{package}/(action|srv)/', f'{package}/msg/',
                                                 defs[name])
        self._as_msg = _jazzy_with(renamed)

    def __contains__(self, msgtype: str) -> bool:
        return msgtype in self.typestore.types

    def definition(self, msgtype: str) -> tuple[str, str]:
        """(concatenated msg definition, RIHS01 hash) of a known type."""
        if '/msg/' in msgtype:
            text, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
            return text, self.typestore.hash_rihs01(msgtype)
        text, _ = self._as_msg.generate_msgdef(as_msg_name(msgtype), ros_version=2)
        for name in self._derived:
            package, _, short = name.split('/')
            text = re.sub(rf'^MSG: {package}/{short}$', f'MSG: {name}', text, flags=re.MULTILINE)
            text = re.sub(rf'^{package}/{short}(?=[\[\s])', short, text, flags=re.MULTILINE)
        return text, self.typestore.hash_rihs01(msgtype)


# ---------------------------------------------------------------------- QoS
@dataclass(frozen=True)
class QosOffer:
    """What one publisher offers (plain values, converted from rclpy by the node)."""

    reliability: str                 # 'reliable' | 'best_effort'
    durability: str                  # 'transient_local' | 'volatile'
    history: str = 'keep_last'       # 'keep_last' | 'keep_all'
    depth: int = 10
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS

    def to_rosbags(self) -> Qos:
        def t(ns: int) -> QosTime:
            return QosTime(*divmod(int(ns), 1_000_000_000))
        return Qos(history=QosHistory[self.history.upper()], depth=int(self.depth),
                   reliability=QosReliability[self.reliability.upper()],
                   durability=QosDurability[self.durability.upper()],
                   deadline=t(self.deadline_ns), lifespan=t(self.lifespan_ns),
                   liveliness=QosLiveliness[self.liveliness.upper()],
                   liveliness_lease_duration=t(self.liveliness_lease_duration_ns),
                   avoid_ros_namespace_conventions=False)


@dataclass(frozen=True)
class SubscriptionQos:
    reliability: str
    durability: str
    depth: int


def adapted_subscription_qos(offers: Sequence[QosOffer], min_depth: int = 100) -> SubscriptionQos:
    """What to ask so that every publisher matches and nothing latched is missed (rosbag2's rule).

    Reliable only when every publisher is reliable (a reliable request does not match a best-effort
    offer); transient-local only when every publisher is (it would not match a volatile one), so
    that latched samples published before the recorder joined are still delivered. The depth
    covers the deepest publisher history and at least `min_depth` (bursts while writing).
    """
    if not offers:
        return SubscriptionQos('reliable', 'volatile', min_depth)
    reliable = all(o.reliability == 'reliable' for o in offers)
    latched = all(o.durability == 'transient_local' for o in offers)
    depth = max([min_depth] + [o.depth for o in offers])
    return SubscriptionQos('reliable' if reliable else 'best_effort',
                           'transient_local' if latched else 'volatile', depth)


def matches_every_offer(asked: SubscriptionQos, offers: Sequence[QosOffer]) -> bool:
    """True when a subscription with `asked` receives from every publisher offering `offers`."""
    return all((asked.reliability == 'best_effort' or o.reliability == 'reliable')
               and (asked.durability == 'volatile' or o.durability == 'transient_local')
               for o in offers)


# ---------------------------------------------------------------------- writer
class BagWriter:
    """One rosbag2 (MCAP, version 9): connections added as topics appear, CDR written as received.

    Thread-safe (one lock), so subscription callbacks on any thread may write; `close` finishes
    the MCAP and writes metadata.yaml; writing after close is an error.
    """

    def __init__(self, path: Path | str, types: BagTypes) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f'bag {self.path} exists already; rosbag2 bags are never overwritten')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.types = types
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._closed = False

    def add_topic(self, topic: str, msgtype: str, offers: Sequence[QosOffer] = ()) -> None:
        """Register a topic of a (typestore-known) type with its publishers' QoS offers."""
        if msgtype not in self.types:
            raise ValueError(f'message type {msgtype} of topic {topic} is not in the typestore')
        msgdef, rihs01 = self.types.definition(msgtype)
        with self._lock:
            if topic in self._connections:
                return
            self._connections[topic] = self._writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                offered_qos_profiles=[o.to_rosbags() for o in offers])
            self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, timestamp_ns: int, cdr: bytes) -> None:
        """Append one serialized message (CDR with its encapsulation header) received at timestamp_ns."""
        with self._lock:
            if self._closed:
                raise ValueError(f'bag {self.path} is closed')
            self._writer.write(self._connections[topic], int(timestamp_ns), cdr)
            self.counts[topic] += 1

    def flush(self) -> None:
        """Put every message written so far into the file: end the pending MCAP chunk (rosbags
        ends one only at 1 MiB) and flush it to the OS, so a crash loses only what came after."""
        with self._lock:
            if self._closed:
                return
            storage = self._writer.storage
            if storage.chunk.msgs:
                storage.close_chunk()
            storage.bio.flush()
            os.fsync(storage.bio.fileno())

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        with self._lock:
            if not self._closed:
                self._writer.close()
                self._closed = True


# ---------------------------------------------------------------------- reading
_DERIVED_NAME = re.compile(r'\b([A-Z][A-Za-z0-9]*(?:_[A-Za-z0-9]+)+)\b')


def mcap_ros2_schema(schema_name: str, schema_text: str) -> tuple[str, str]:
    """A stored definition renamed so mcap-ros2-support can parse it: (schema name, text).

    Its vendored rosidl parser rejects type names with an underscore, so every action- or
    service-derived type (`Rearrange_FeedbackMessage`, ...) fails to decode (foxglove/mcap#337).
    Dropping the underscores from type names, in the schema name, the `MSG:` headers and the
    field types alike, leaves the layout (and so the CDR decoding) unchanged; field and
    constant names are kept.
    """
    def strip(match: re.Match) -> str:
        return match.group(1).replace('_', '')

    lines = []
    for line in schema_text.splitlines():
        if line.startswith('MSG: '):
            line = 'MSG: ' + _DERIVED_NAME.sub(strip, line[5:])
        elif line and not line.startswith(('#', '=')):
            head, sep, rest = line.partition(' ')
            line = _DERIVED_NAME.sub(strip, head) + sep + rest
        lines.append(line)
    return _DERIVED_NAME.sub(strip, schema_name), '\n'.join(lines)



# ---------------------------------------------------------------------- recovery
MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagError(ValueError):
    """A bag directory that cannot be read or recovered; the message says why."""


@dataclass
class RecoveryReport:
    """What recover_bag found: messages per topic kept, and whether the MCAP's tail was cut."""

    bag: Path
    counts: dict[str, int] = field(default_factory=dict)
    truncated: bool = False
    kept_original: Path | None = None

    def summary(self) -> str:
        if self.kept_original is None:
            return f'{self.bag}: complete already (closed by its recorder), nothing to recover'
        total = sum(self.counts.values())
        tail = 'truncated tail dropped' if self.truncated else 'complete'
        return (f'{self.bag}: {total} messages on {len(self.counts)} topics recovered ({tail}); '
                f'original kept as {self.kept_original}')


def mcap_file(bag: Path) -> Path:
    """The one MCAP file of a bag directory."""
    files = sorted(bag.glob('*.mcap'))
    if not bag.is_dir() or len(files) != 1:
        raise BagError(f'{bag} is not a bag directory with one .mcap file')
    return files[0]


def is_finished(path: Path) -> bool:
    """True when the MCAP ends with its footer magic (its writer closed it)."""
    size = path.stat().st_size
    if size < 2 * len(MCAP_MAGIC):
        return False
    with path.open('rb') as f:
        f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        return f.read() == MCAP_MAGIC


def readable_records(path: Path):
    """(schemas, channels, messages, truncated) of every complete record, in file order.

    The stream reader walks the records one by one (chunks decompressed) and stops where the
    file was cut: a record that runs past the end, or nothing after the last complete one.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels, messages = {}, {}, []
    truncated = False
    with path.open('rb') as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(record)
        except Exception:  # noqa: BLE001 - whatever the cut looks like, the prefix is kept
            truncated = True
    if not truncated and not is_finished(path):
        truncated = True
    return schemas, channels, messages, truncated


def _offered_qos(channel) -> list:
    text = channel.metadata.get('offered_qos_profiles', '')
    return parse_qos(text) if text.strip() else []


def recover_bag(bag: Path | str, types: BagTypes | None = None) -> RecoveryReport:
    """Rewrite the readable part of a bag's MCAP into a finished bag with metadata.yaml.

    The original file is kept beside it as `<name>.mcap.truncated`. `types` (the recorder's)
    supplies each type's RIHS01 hash for metadata.yaml; without it the hash is left empty.
    """
    bag = Path(bag)
    source = mcap_file(bag)
    if (bag / 'metadata.yaml').is_file() and is_finished(source):
        return RecoveryReport(bag)
    schemas, channels, messages, truncated = readable_records(source)
    if not channels:
        raise BagError(f'{source} holds no complete channel record: nothing to recover')
    staging = Path(tempfile.mkdtemp(prefix=f'.{bag.name}-', dir=bag.parent))
    try:
        out = staging / bag.name
        writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        connections, counts = {}, {}
        for cid, channel in channels.items():
            schema = schemas.get(channel.schema_id)
            if schema is None:
                continue
            rihs01 = types.typestore.hash_rihs01(schema.name) if types and schema.name in types else ''
            connections[cid] = writer.add_connection(
                channel.topic, schema.name, msgdef=schema.data.decode(), rihs01=rihs01,
                serialization_format=channel.message_encoding,
                offered_qos_profiles=_offered_qos(channel))
            counts[channel.topic] = 0
        for message in messages:
            if message.channel_id in connections:
                writer.write(connections[message.channel_id], message.log_time, message.data)
                counts[channels[message.channel_id].topic] += 1
        writer.close()
        kept = source.with_name(source.name + '.truncated')
        source.rename(kept)
        (bag / 'metadata.yaml').unlink(missing_ok=True)
        for produced in out.iterdir():
            shutil.move(str(produced), bag / produced.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return RecoveryReport(bag, counts, truncated, kept)


def check_readable(bag: Path | str) -> None:
    """BagError naming the fix when a bag was not closed (no metadata.yaml or no MCAP footer)."""
    bag = Path(bag)
    source = mcap_file(bag)
    if not (bag / 'metadata.yaml').is_file() or not is_finished(source):
        raise BagError(f'{bag} was not closed by its recorder (crashed?): run '
                       f'`dual-arm-bag recover {bag}` to make its complete part readable')


def _installed_types() -> BagTypes | None:
    try:
        from ament_index_python.packages import get_package_share_directory
        return BagTypes([(get_package_share_directory('dual_arm_msgs'), 'dual_arm_msgs')])
    except Exception:  # noqa: BLE001 - hashes are optional
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """dual-arm-bag recover BAG: make a crashed recording readable (exit 2 and one line on error)."""
    parser = argparse.ArgumentParser(prog='dual-arm-bag', description=main.__doc__)
    sub = parser.add_subparsers(dest='command', required=True)
    recover = sub.add_parser('recover', help='rewrite the complete part of an unclosed bag, with '
                                             'metadata.yaml (as ros2 bag reindex)')
    recover.add_argument('bag', type=Path, help='the bag directory')
    args = parser.parse_args(argv)
    try:
        report = recover_bag(args.bag, _installed_types())
    except (BagError, OSError) as error:
        print(f'dual-arm-bag: {error}', file=sys.stderr)
        return 2
    print(report.summary())
    return 0


if __name__ == '__main__':
    sys.exit(main())
