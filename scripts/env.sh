# Source this to use the built workspace: ROS 2 Jazzy (apt or wheels), the venv, and install/.
# shellcheck shell=bash
_DUAL_ARM_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_DUAL_ARM_VENV="${DUAL_ARM_VENV:-$_DUAL_ARM_ROOT/.venv}"
if [[ -f /opt/ros/jazzy/setup.bash ]]; then
    # shellcheck disable=SC1091
    source /opt/ros/jazzy/setup.bash
else
    # With the PyPI wheels the venv itself is the ROS prefix.
    export AMENT_PREFIX_PATH="$_DUAL_ARM_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
fi
# shellcheck disable=SC1091
source "$_DUAL_ARM_VENV/bin/activate"
# shellcheck disable=SC1091
source "$_DUAL_ARM_ROOT/install/setup.bash"
# Fast DDS' shared-memory transport can lose data in containers; UDP on loopback is reliable.
export FASTDDS_BUILTIN_TRANSPORTS="${FASTDDS_BUILTIN_TRANSPORTS:-UDPv4}"
unset _DUAL_ARM_ROOT _DUAL_ARM_VENV
