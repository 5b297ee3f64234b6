# The project environment: sourced by the Makefile, ./lprf, the tests and every node process, so that
# rclpy finds the ROS 2 wheels' libraries without re-executing the interpreter (ros-wheels-bootstrapper
# does that unless _ROS_WHEELS_BOOTSTRAP_COMPLETE=1 and LD_LIBRARY_PATH are already set).
# With a real ROS install, source /opt/ros/jazzy/setup.bash and install/setup.bash instead (docs/environment.md).
LPRF_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
LPRF_VENV="${LPRF_VENV:-$LPRF_ROOT/.venv}"
export LPRF_ROOT LPRF_VENV

_lprf_site="$LPRF_VENV/lib/python3.11/site-packages"
_lprf_ifaces="$LPRF_ROOT/install/lprf_interfaces"
_lprf_libs="$LPRF_VENV/lib:$_lprf_ifaces/lib"
for _d in "$_lprf_site"/ros_*.libs; do [ -d "$_d" ] && _lprf_libs="$_lprf_libs:$_d"; done
case ":${LD_LIBRARY_PATH:-}:" in
  *":$LPRF_VENV/lib:"*) ;;
  *) export LD_LIBRARY_PATH="$_lprf_libs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;;
esac
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export AMENT_PREFIX_PATH="$_lprf_ifaces:$LPRF_VENV"
export CMAKE_PREFIX_PATH="$_lprf_ifaces:$LPRF_VENV"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Fast DDS: shared memory large enough for 5 MP images, quick acknowledgements (see the file).
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$LPRF_ROOT/src/lprf/lprf/fastdds_profiles.xml}"
# One OpenBLAS thread a process unless the user chose: the node set's processes share few cores, and beside
# busy ones OpenBLAS's threads wait for one another on every small matrix (a calibration test took 164 s
# instead of 18 beside two busy loops; docs/environment.md).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
# DDS discovery stays on this machine unless the user widens it (SUBNET beside a robot; see docs/environment.md).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
# The Python packages run from their sources; the interfaces from the colcon install space.
_lprf_py="$_lprf_ifaces/lib/python3.11/site-packages"
for _p in lprf lprf_sim lprf_bringup lprf_camera lprf_table lprf_tracker lprf_calibration lprf_reconstruction lprf_inspection; do
  _lprf_py="$_lprf_py:$LPRF_ROOT/src/$_p"
done
case ":${PYTHONPATH:-}:" in
  *":$LPRF_ROOT/src/lprf:"*) ;;
  *) export PYTHONPATH="$_lprf_py${PYTHONPATH:+:$PYTHONPATH}" ;;
esac
export PATH="$LPRF_VENV/bin:$PATH"
unset _lprf_site _lprf_ifaces _lprf_libs _lprf_py _d _p
