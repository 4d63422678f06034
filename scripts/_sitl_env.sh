# Shared by scripts/demo and scripts/test: point quadctl at the real-firmware builds in
# ../shared/sitl/ when they are there (QUADCTL_ARDUCOPTER_SITL, QUADCTL_PX4_SITL; a value
# already set wins). Sourced, not run. Sets shared_sitl to the directory (empty if absent).
shared_sitl="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)/shared/sitl"
if [ -d "$shared_sitl" ]; then
    export QUADCTL_ARDUCOPTER_SITL="${QUADCTL_ARDUCOPTER_SITL:-$shared_sitl/ardupilot/arducopter}"
    export QUADCTL_PX4_SITL="${QUADCTL_PX4_SITL:-$shared_sitl/px4}"
else
    shared_sitl=""
fi
