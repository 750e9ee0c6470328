# The per-frame outcome of the cloth tracker: how the pose estimate for one synchronized set of
# camera images was obtained and how well the projected model fits the silhouettes.
#
# Array-length rules: len(contour_residual_px) == len(cameras).

# header.stamp: the stamp of the camera frame set this status is about (the same stamp as the
# pose published for it). header.frame_id: 'world'.
std_msgs/Header header

# Index of the frame set since the tracker started (0-based), counting every frame set received,
# including those that were skipped or failed.
uint32 frame_index

# Number of pose-optimisation iterations used for this frame (0 if the frame was not tracked).
uint32 iterations

# Names of the cameras whose silhouettes were used (e.g. 'cam0'), in the order of
# contour_residual_px.
string[] cameras

# Mean contour residual per camera, px: mean distance from each point of the projected model's
# contour to the closest point of that camera's silhouette contour, after the last iteration.
# Same length and order as cameras. NaN if no contour point could be matched.
float32[] contour_residual_px

# True if the optimisation met its convergence criterion before the iteration limit.
bool converged

# Wall-clock time the tracker spent on this frame, ms (from receiving the last input of the frame
# set to publishing the result).
float32 processing_time_ms

# Outcome of the frame.
# OUTCOME_OK: tracked, converged, residuals within bounds.
# OUTCOME_DOUBTFUL: tracked, but not converged or residuals above the doubt threshold.
# OUTCOME_REINITIALIZED: tracking was lost and the pose was re-initialised on this frame.
# OUTCOME_FAILED: no pose could be estimated for this frame; the previous pose is kept.
# OUTCOME_DEFECT: the input was defective (missing or mismatched camera image, bad stamp,
# empty silhouette) and the frame was not tracked; reason names the defect.
uint8 OUTCOME_OK=0
uint8 OUTCOME_DOUBTFUL=1
uint8 OUTCOME_REINITIALIZED=2
uint8 OUTCOME_FAILED=3
uint8 OUTCOME_DEFECT=4
# One of the OUTCOME_* constants.
uint8 outcome

# Human-readable reason for any outcome other than OUTCOME_OK (one line); empty for OUTCOME_OK.
string reason

# Number of input defects seen since the tracker started (cumulative count of frames with
# OUTCOME_DEFECT).
uint32 defects
