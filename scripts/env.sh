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
# The command-line tools (dual-arm-eval, dual-arm-labels, ...) are installed, like the nodes, in
# install/<pkg>/lib/<pkg> for `ros2 run`; put just those on PATH too (not the generic node names).
_DUAL_ARM_BIN="$_DUAL_ARM_ROOT/install/dual_arm_bin"
mkdir -p "$_DUAL_ARM_BIN"
for _tool in "$_DUAL_ARM_ROOT"/install/*/lib/*/dual-arm-*; do
    [[ -e "$_tool" ]] && ln -sf "$_tool" "$_DUAL_ARM_BIN/"
done
case ":$PATH:" in *":$_DUAL_ARM_BIN:"*) ;; *) export PATH="$_DUAL_ARM_BIN:$PATH" ;; esac
# Fast DDS' shared-memory transport can lose data in containers; UDP on loopback is reliable.
export FASTDDS_BUILTIN_TRANSPORTS="${FASTDDS_BUILTIN_TRANSPORTS:-UDPv4}"
unset _DUAL_ARM_ROOT _DUAL_ARM_VENV _DUAL_ARM_BIN _tool
