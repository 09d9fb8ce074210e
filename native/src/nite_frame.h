// NiTE2 user-tracker frame -> protocol skeleton frame record.
#ifndef KINECT_MOCAP_NITE_FRAME_H
#define KINECT_MOCAP_NITE_FRAME_H

#include <cstddef>
#include <string>
#include <vector>

#include "kinect_mocap_protocol.h"
#include "nite2_abi.h"

namespace kinect_mocap {

// Every user in the frame except those NiTE reports as LOST (they left; NiTE drops them next frame),
// each with its skeleton state, 15 joint positions (sensor mm, as NiTE gives them: a joint NiTE has
// not seen keeps confidence 0), confidences, orientations and orientation confidences. The floor is
// valid when NiTE's floor confidence is above 0. `user_stride` is sizeof(NiteUserData) of the
// loaded NiTE version; users NiTE flags NEW are appended to `new_users` (to start their tracking).
protocol::SkeletonFrame to_protocol_frame(const nite2::NiteUserTrackerFrame& frame, size_t user_stride,
                                          std::vector<nite2::NiteUserId>& new_users);

// Empty when every user of the frame reads as NiTE2 writes it (id 1..32767, user-state flags within
// VISIBLE|NEW|LOST, skeleton state 0..7, and for a tracked skeleton joint types 0..14 in order);
// else what is wrong: the loaded library's struct layout is not the one its version implies.
std::string check_layout(const nite2::NiteUserTrackerFrame& frame, size_t user_stride);

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_NITE_FRAME_H
