# The skycompass heading solution of one camera frame.
#
# header.stamp is the frame's capture time (the middle of its exposure); header.frame_id is
# the vehicle body the heading is of (base_link). Angles are in degrees. A float64 field that
# has no value for this frame (no sun position, no fit) is NaN.

std_msgs/Header header

# Whether heading_deg is a heading the data supports (NMEA status A). When false (status V),
# error_reason says why; heading_deg can still hold a value that an integrity check refused.
bool valid

# True heading of the vehicle's forward axis, clockwise from true north, [0, 360).
float64 heading_deg
# The half-turn alternative: the polarization pattern alone fits it equally well.
float64 heading_alt_deg
# 1-sigma uncertainty of heading_deg from the fit.
float64 heading_std_deg
# Whether the half-turn choice was made from the intensity image with a safe margin.
bool ambiguity_resolved
# Relative brightness contrast between the chosen sun half of the sky and the other.
float64 ambiguity_margin

# Where the sun stands, clockwise from forward (sun azimuth minus heading), [0, 360), and
# its half-turn alternative.
float64 sun_bearing_deg
float64 sun_bearing_alt_deg
# Fitted sun elevation and its 1-sigma.
float64 sun_elevation_deg
float64 sun_elevation_std_deg
# Sun azimuth (clockwise from true north) and elevation computed from the capture time and
# position (NREL SPA), or given.
float64 sun_azimuth_deg
float64 sun_elevation_expected_deg

# Fitted atmosphere of the sky model: turbidity A = tan(a) and the anti-sun neutral-point
# factors k1, k2 of the improved Berry model.
float64 turbidity_a
float64 k1
float64 k2

# Quality figures.
# RMS angle-of-polarization residual (the angle whose sine is the RMS of the residual's sine).
float64 residual_rms_deg
# Reduced chi-square of the noise-weighted residual: about 1 when the model explains the sky
# to the sensor's noise.
float64 residual_chi2
# Fraction of the field of view's polarization units within 10 degrees of the model, 0..1.
float64 similarity
# Polarization units that entered the fit; units of the field of view that did not, in all
# and by reason (a channel at full scale, below the dark floor, below the polarization floor).
uint32 units_used
uint32 units_rejected
uint32 rejected_saturated
uint32 rejected_dark
uint32 rejected_low_dop

# How the solution was found: "cold" (global search), "tracking" (from the previous frame),
# or "" (not solved).
string mode
# Iterations of the final refinement.
uint32 iterations

# Why there is no valid heading: "" when valid, else frame_size, too_few_units,
# residual_too_large, sun_elevation, geometry, similarity, residual_structure, sun_position,
# decode, attitude, position, sun_disc, clouds or obstructed. error_message says it in words,
# with the figures.
string error_reason
string error_message

# The sun disc (appended after the fields above: a recording written before them ends at
# error_message, and readers take the disc as unreported). sun_disc is "used" (found where the
# sun should be, in agreement with the polarization, fused into heading_deg; it settled the
# half-turn), "not_visible", "rejected" (not a usable disc, or one that disagrees with the
# solution: then valid is false and error_reason is sun_disc) or "disabled"; sun_disc_reason
# says why it is not visible or was rejected.
string sun_disc
string sun_disc_reason
# The sun bearing from the disc (clockwise from forward) and its 1-sigma, the sun elevation
# from the disc, and the degrees of heading a 1-pixel lens error moves the disc's bearing by.
float64 sun_disc_bearing_deg
float64 sun_disc_bearing_std_deg
float64 sun_disc_elevation_deg
float64 sun_disc_heading_deg_per_px

# Share of the field of view's polarization units that entered the fit, 0..1: the sky that
# clouds, obstructions and the vehicle's static mask left usable. Appended after the sun disc's
# fields: readers take a message that ends before it as NaN.
float64 usable_sky_fraction
