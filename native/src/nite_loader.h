// Load NiTE2 at run time from the path the user configured and check that its ABI is one the helper
// knows (NiTE 2.2 or 2.3 struct layouts) before any of its structs is read.
#ifndef KINECT_MOCAP_NITE_LOADER_H
#define KINECT_MOCAP_NITE_LOADER_H

#include <cstddef>
#include <string>

#include "nite2_abi.h"

namespace kinect_mocap {

struct NiteApi {
    void* library = nullptr;
    std::string path;
    nite2::NiteVersion version{};
    size_t user_stride = 0;         // sizeof(NiteUserData) of the loaded version
    std::string test_double_label;  // non-empty when the library says it is the project's test double
    std::string warning;            // something the user should fix, though loading worked

    nite2::niteInitialize_fn initialize = nullptr;
    nite2::niteShutdown_fn shutdown = nullptr;
    nite2::niteInitializeUserTrackerByDevice_fn init_user_tracker_by_device = nullptr;
    nite2::niteShutdownUserTracker_fn shutdown_user_tracker = nullptr;  // optional
    nite2::niteReadUserTrackerFrame_fn read_user_tracker_frame = nullptr;
    nite2::niteUserTrackerFrameRelease_fn user_tracker_frame_release = nullptr;
    nite2::niteStartSkeletonTracking_fn start_skeleton_tracking = nullptr;
    nite2::niteSetSkeletonSmoothing_fn set_skeleton_smoothing = nullptr;

    std::string version_string() const;
};

// Returns kExitOk, kExitNiteNotFound (no file / dlopen failed) or kExitNiteAbi (a required symbol
// is missing, or a NiTE version whose layouts the helper does not know); `error` says which.
int load_nite(const std::string& path, NiteApi& api, std::string& error);

void unload_nite(NiteApi& api);

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_NITE_LOADER_H
