"""The node set on a real ROS 2 install: `ros2 launch lprf_bringup lprf.launch.py profile:=sim` (or hardware, or
a profile YAML). It reads the same profile and parameter file as `lprf up`, so the two cannot drift; ROS's
launch supervises (respawn) instead of lprf up."""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from lprf import names
from lprf_bringup.bringup import default_folders, load_profile, ros_package_and_executable


def _processes(context):
    namespace = LaunchConfiguration("namespace").perform(context)
    run_dir, output_dir = default_folders(namespace)  # as lprf up: folders of the namespace's own
    profile = load_profile(
        LaunchConfiguration("profile").perform(context),
        LaunchConfiguration("run_dir").perform(context) or run_dir,
        LaunchConfiguration("output_dir").perform(context) or output_dir,
        namespace,
    )
    actions = []
    for spec in profile.processes:
        if spec.helper:
            actions.append(ExecuteProcess(cmd=["python3", *spec.argv], name=spec.name, output="log", respawn=True))
        else:
            package, executable = ros_package_and_executable(spec)
            actions.append(
                Node(
                    package=package,
                    executable=executable,
                    respawn=True,
                    respawn_delay=1.0,
                    output="screen",
                    ros_arguments=spec.argv[spec.argv.index("--ros-args") + 1 :],
                )
            )
    return actions


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument("profile", default_value="sim", description="sim, hardware or a profile YAML"),
            DeclareLaunchArgument("run_dir", default_value="", description="default lprf_run[_NAMESPACE]"),
            DeclareLaunchArgument("output_dir", default_value="", description="default lprf_output[_NAMESPACE]"),
            DeclareLaunchArgument(
                "namespace", default_value=names.DEFAULT_NAMESPACE, description="the nodes' namespace (two rigs: two)"
            ),
            OpaqueFunction(function=_processes),
        ]
    )
