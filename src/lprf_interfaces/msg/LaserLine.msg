# The laser line tracked in one camera image: one sub-pixel point per image row (or column).

# Stamp and frame of the image the line was found in.
std_msgs/Header header

uint32 image_width
uint32 image_height

# The line is searched along image rows (one point per row: the line runs roughly vertically)
# or along columns (one point per column: the line runs roughly horizontally).
uint8 SCAN_ROWS = 0
uint8 SCAN_COLUMNS = 1
uint8 scan_direction

# Sub-pixel point positions, pixels; distorted image coordinates unless `undistorted` is true.
float32[] u
float32[] v
# Per point: peak intensity (digital numbers), line width (pixels, Gaussian sigma) and a quality
# figure in [0, 1] (1: clean, unsaturated, single peak).
float32[] peak_intensity
float32[] width
float32[] quality
bool undistorted

# Rotary-table angle (rad) at the image's exposure, when known.
bool table_angle_valid
float64 table_angle

# Sequence number of the source frame as counted by the camera.
uint64 frame_sequence

# True when a laser-off image taken at the same table angle, with the table standing still, was
# subtracted before tracking (the camera's laser_off_every strobe): ambient light does not bias the line.
bool laser_off_subtracted
