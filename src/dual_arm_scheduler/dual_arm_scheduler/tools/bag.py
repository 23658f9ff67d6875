"""rosbag2 (MCAP, metadata version 9) writing through the `rosbags` library, without ROS.

The recorder node hands over serialized CDR exactly as it came off the wire; this module owns the
bag: a Jazzy typestore with every interface of an interface package registered from its installed
`.msg` / `.srv` / `.action` files (including the types ROS derives from a service or action:
`Name_Request`, `Name_Goal`, `Name_FeedbackMessage`, ...), one connection per topic with the QoS
profiles its publishers offered (so `ros2 bag play` can offer the same, latched topics included),
and a clean close. It also decides the QoS a recorder subscribes with from those offers, the way
rosbag2 adapts its request.
"""
from __future__ import annotations

import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import StoragePlugin, Writer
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

