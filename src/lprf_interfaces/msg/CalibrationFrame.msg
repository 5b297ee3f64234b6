# One frame of a calibration session, as the calibration node stores it in session_dir/<step>/.
# /lprf/calibration/frame: frames given to the node by anyone (a bag replay, a remote capture tool).
# /lprf/calibration/collected: every frame the node stored, whatever its source (camera Capture or topic),
# so that recording this topic records the session.
std_msgs/Header header
# camera, laser or table
string step
# The frame; for the laser step the laser-on frame of a laser-off/on pair.
sensor_msgs/Image image
# The laser step's laser-off frame; empty otherwise.
sensor_msgs/Image laser_off_image
# The table step's angle (rad) at the exposure.
bool table_angle_valid
float64 table_angle
# The board in view, so that a replayed session is calibrated with its own board whatever the receiving
# node's board parameters; an empty pattern: the receiver's own board.
CalibrationBoard board
