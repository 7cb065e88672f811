# What skycompass knows about one raw frame besides its pixels: the camera's settings and the
# frame's readout. Recorded with the header, stamp and log time of its image.
#
# A float64 field without a value is NaN; the other fields say how they mark "not known".

std_msgs/Header header

# The camera's pixel format (GenICam name: Mono8, Mono12p, Mono12Packed, Mono12, Mono16); ""
# when not known. The image carries the pixels unpacked (mono8 or mono16).
string pixel_format
# Significant bits per pixel: 8, 12 or 16; 0 when not known.
uint8 bits

# Exposure time, microseconds, and analog gain, dB.
float64 exposure_us
float64 gain_db
# The camera's own timestamp of the frame, nanoseconds on its own clock, when
# has_device_timestamp.
bool has_device_timestamp
uint64 device_timestamp_ns
# Serial number of the camera; "" when not known.
string camera_serial
# The camera's frame counter, when has_frame_counter.
bool has_frame_counter
uint64 frame_counter
# The camera's DeviceTemperature at the frame, degrees Celsius.
float64 device_temperature_c

# Readout. Mirroring (GenICam ReverseX, ReverseY) applies to the whole sensor, before the
# region of interest.
bool reverse_x
bool reverse_y
# Full sensor size in raw pixels, when the frame is a region of interest of it; 0 when not
# given (the frame is the whole sensor).
uint32 sensor_width
uint32 sensor_height
# Region-of-interest offset in the mirrored sensor image (GenICam OffsetX, OffsetY), raw
# pixels; -1 when not given (read as 0).
int64 offset_x
int64 offset_y
