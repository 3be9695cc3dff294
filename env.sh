# Source me from the repository root: `. ./env.sh`
# Activates the venv (a ROS 2 Jazzy prefix built from PyPI wheels), overlays the colcon install
# space, and puts the `positioner` command on PATH.
_positioner_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")" && pwd)"
source "$_positioner_root/.venv/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export LD_LIBRARY_PATH="$VIRTUAL_ENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
if [ -f "$_positioner_root/install/setup.bash" ]; then
  source "$_positioner_root/install/setup.bash"
fi
export PATH="$_positioner_root/install/positioner_bringup/lib/positioner_bringup:$PATH"
unset _positioner_root
