#include "nite_frame.h"

#include <cstdint>
#include <cstring>

namespace kinect_mocap {

protocol::SkeletonFrame to_protocol_frame(const nite2::NiteUserTrackerFrame& frame, size_t user_stride,
                                          std::vector<nite2::NiteUserId>& new_users) {
    protocol::SkeletonFrame out;
    out.timestamp_us = frame.timestamp;
    out.frame_index = frame.frameIndex;
    if (frame.floorConfidence > 0.0f) {
        out.has_floor = true;
        out.floor_confidence = frame.floorConfidence;
        const nite2::NitePoint3f& p = frame.floor.point;
        const nite2::NitePoint3f& n = frame.floor.normal;
        const float point[3] = {p.x, p.y, p.z}, normal[3] = {n.x, n.y, n.z};
        for (int k = 0; k < 3; ++k) {
            out.floor_point_mm[k] = point[k];
            out.floor_normal[k] = normal[k];
        }
    }
    const uint8_t* base = reinterpret_cast<const uint8_t*>(frame.pUser);
    for (int i = 0; i < frame.userCount && base != nullptr; ++i) {
        // Copy out through the stride of the loaded version: NiTE 2.3's NiteUserData is 4 bytes longer,
        // its extra int after the skeleton state, so every field read here sits at the same offset.
        nite2::NiteUserData user;
        std::memcpy(&user, base + static_cast<size_t>(i) * user_stride, sizeof user);
        if (user.state & nite2::NITE_USER_STATE_NEW) new_users.push_back(user.id);
        if (user.state & nite2::NITE_USER_STATE_LOST) continue;
        protocol::UserSkeleton u;
        u.user_id = user.id;
        u.state = static_cast<uint8_t>(user.skeleton.state);
        u.has_orientation = true;
        for (int j = 0; j < protocol::kJointCount; ++j) {
            const nite2::NiteSkeletonJoint& jt = user.skeleton.joints[j];
            u.positions_mm[j][0] = jt.position.x;
            u.positions_mm[j][1] = jt.position.y;
            u.positions_mm[j][2] = jt.position.z;
            u.confidence[j] = jt.positionConfidence;
            u.orientations[j][0] = jt.orientation.x;
            u.orientations[j][1] = jt.orientation.y;
            u.orientations[j][2] = jt.orientation.z;
            u.orientations[j][3] = jt.orientation.w;
            u.orientation_confidence[j] = jt.orientationConfidence;
        }
        out.users.push_back(u);
    }
    return out;
}

std::string check_layout(const nite2::NiteUserTrackerFrame& frame, size_t user_stride) {
    if (frame.userCount < 0 || frame.userCount > 64 || (frame.userCount > 0 && frame.pUser == nullptr))
        return "user count " + std::to_string(frame.userCount);
    const uint8_t* base = reinterpret_cast<const uint8_t*>(frame.pUser);
    const int known_flags = nite2::NITE_USER_STATE_VISIBLE | nite2::NITE_USER_STATE_NEW | nite2::NITE_USER_STATE_LOST;
    for (int i = 0; i < frame.userCount; ++i) {
        nite2::NiteUserData u;
        std::memcpy(&u, base + static_cast<size_t>(i) * user_stride, sizeof u);
        const std::string who = "user " + std::to_string(i + 1) + " of " + std::to_string(frame.userCount);
        if (u.id <= 0) return who + " has id " + std::to_string(u.id);
        if (u.state & ~known_flags) return who + " has user state " + std::to_string(u.state);
        if (u.skeleton.state < 0 || u.skeleton.state > 7) return who + " has skeleton state " + std::to_string(u.skeleton.state);
        if (u.skeleton.state != nite2::NITE_SKELETON_TRACKED) continue;
        for (int j = 0; j < nite2::kJointCount; ++j)
            if (u.skeleton.joints[j].jointType != j)
                return who + ": joint " + std::to_string(j) + " reads as joint type " +
                       std::to_string(u.skeleton.joints[j].jointType);
    }
    return std::string();
}

}  // namespace kinect_mocap
