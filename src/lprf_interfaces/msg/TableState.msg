# State of the rotary table.
std_msgs/Header header

# Angle, rad; velocity, rad/s; target of the current motion, rad.
float64 angle
float64 velocity
float64 target
bool moving
bool homed

uint16 FAULT_NONE = 0
uint16 FAULT_DISCONNECTED = 1
uint16 FAULT_CONTROLLER = 2
uint16 FAULT_TIMEOUT = 3
uint16 FAULT_PROTOCOL = 4
uint16 FAULT_STALL = 5
uint16 FAULT_POWER_OFF = 6
uint16 fault_code
string fault_text
