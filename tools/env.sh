# Source me (bash): the environment of a built clothmocap workspace.
#   . tools/env.sh
# Activates .venv, sources install/setup.bash and exports the DDS settings every clothmocap
# process needs (shipped Fast DDS profile, localhost discovery, a free ROS_DOMAIN_ID in
# 100..200 unless CLOTHMOCAP_DOMAIN_ID is set; see clothmocap_bringup/dds.py), and one
# OpenBLAS thread unless OPENBLAS_NUM_THREADS is set (below).
_cm_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ ! -f "$_cm_root/install/setup.bash" ]; then
  echo "tools/env.sh: $_cm_root/install/setup.bash missing: run 'make setup' first" >&2
  return 1
fi
# shellcheck disable=SC1091
. "$_cm_root/.venv/bin/activate"
# shellcheck disable=SC1091
. "$_cm_root/install/setup.bash"
eval "$(python -m clothmocap_bringup.dds ${CLOTHMOCAP_DOMAIN_ID:+--domain-id "$CLOTHMOCAP_DOMAIN_ID"})" \
  || return 1
# One OpenBLAS thread unless the caller set a number: the tracker's linear algebra is small
# (normal equations of 16 unknowns), and OpenBLAS's idle threads spin on the cores that the
# level set's and the refinement rounds' worker threads need.  In one process
# (bench/profile_tracker.py bags/shorts_knee_bending --frames 25 --no-stages --workers 2,
# alternating runs) 398-440 -> 309-391 ms per frame median and 35 % less CPU, the estimates
# identical; the node graph showed no difference beyond its run-to-run spread.
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
unset _cm_root
