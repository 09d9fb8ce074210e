// NiTE2's C ABI as the helper uses it, declared here because NiTE2 is proprietary: no header of it is
// installed and the library is loaded at run time (dlopen) from a path the user configures.
//
// Layouts are NiTE 2.2.0.10's (NiteCTypes.h, x86_64), measured in /work/shared/notes/openni2-nite2.md.
// NiTE 2.3 adds `int internalState` to NiteSkeleton (608 bytes, NiteUserData 668): the helper reads
// users with the stride of the version it loaded (kUserDataSize22 / kUserDataSize23) and only the
// fields before that addition, so one struct declaration serves both. The test double
// (test_double/fake_nite2.cpp) exports exactly these 2.2 layouts.
#ifndef KINECT_MOCAP_NITE2_ABI_H
#define KINECT_MOCAP_NITE2_ABI_H

#include <cstddef>
#include <cstdint>

namespace nite2 {

typedef short NiteUserId;
typedef void* NiteUserTrackerHandle;  // opaque NiteUserTracker*

enum NiteStatus { NITE_STATUS_OK = 0, NITE_STATUS_ERROR = 1, NITE_STATUS_BAD_USER_ID = 2, NITE_STATUS_OUT_OF_FLOW = 3 };

enum NiteSkeletonState {
    NITE_SKELETON_NONE = 0,
    NITE_SKELETON_CALIBRATING = 1,
    NITE_SKELETON_TRACKED = 2,
    // 3..7: calibration errors (not in pose, hands, head, legs, torso)
};

// User state flags (NiteUserState); the PyPI `openni` package's NEW = 3 is wrong.
enum NiteUserStateFlags { NITE_USER_STATE_VISIBLE = 1, NITE_USER_STATE_NEW = 2, NITE_USER_STATE_LOST = 4 };

constexpr int kJointCount = 15;  // HEAD, NECK, L/R SHOULDER, L/R ELBOW, L/R HAND, TORSO, L/R HIP, L/R KNEE, L/R FOOT

struct NitePoint3f { float x, y, z; };
struct NiteQuaternion { float x, y, z, w; };
struct NiteBoundingBox { NitePoint3f min, max; };
struct NitePlane { NitePoint3f point, normal; };

struct NiteSkeletonJoint {
    int jointType;
    NitePoint3f position;
    float positionConfidence;
    NiteQuaternion orientation;
    float orientationConfidence;
};

struct NiteSkeleton {
    NiteSkeletonJoint joints[kJointCount];
    int state;  // NiteSkeletonState
};

struct NitePoseData {
    int type;
    int state;
};

struct NiteUserData {
    NiteUserId id;
    NiteBoundingBox boundingBox;
    NitePoint3f centerOfMass;
    int state;  // NiteUserStateFlags
    NiteSkeleton skeleton;
    NitePoseData poses[2];
};

struct NiteUserMap {
    NiteUserId* pixels;
    int width;
    int height;
    int stride;
};

// pDepthFrame is an OniFrame* (the depth frame the tracker ran on).
struct NiteUserTrackerFrame {
    int userCount;
    NiteUserData* pUser;
    NiteUserMap userMap;
    void* pDepthFrame;
    uint64_t timestamp;
    int frameIndex;
    float floorConfidence;
    NitePlane floor;
};

struct NiteVersion {
    int major, minor, maintenance, build;
};

static_assert(sizeof(NiteSkeletonJoint) == 40, "NiteSkeletonJoint is 40 bytes in NiTE 2.2");
static_assert(offsetof(NiteSkeletonJoint, position) == 4 && offsetof(NiteSkeletonJoint, positionConfidence) == 16 &&
                  offsetof(NiteSkeletonJoint, orientation) == 20 && offsetof(NiteSkeletonJoint, orientationConfidence) == 36,
              "NiteSkeletonJoint field offsets (NiTE 2.2)");
static_assert(sizeof(NiteSkeleton) == 604 && offsetof(NiteSkeleton, state) == 600, "NiteSkeleton (NiTE 2.2)");
static_assert(sizeof(NiteUserData) == 664, "NiteUserData is 664 bytes in NiTE 2.2");
static_assert(offsetof(NiteUserData, boundingBox) == 4 && offsetof(NiteUserData, centerOfMass) == 28 &&
                  offsetof(NiteUserData, state) == 40 && offsetof(NiteUserData, skeleton) == 44 &&
                  offsetof(NiteUserData, poses) == 648,
              "NiteUserData field offsets (NiTE 2.2)");
static_assert(sizeof(NiteUserTrackerFrame) == 88, "NiteUserTrackerFrame is 88 bytes in NiTE 2.2");
static_assert(offsetof(NiteUserTrackerFrame, pUser) == 8 && offsetof(NiteUserTrackerFrame, userMap) == 16 &&
                  offsetof(NiteUserTrackerFrame, pDepthFrame) == 40 && offsetof(NiteUserTrackerFrame, timestamp) == 48 &&
                  offsetof(NiteUserTrackerFrame, frameIndex) == 56 &&
                  offsetof(NiteUserTrackerFrame, floorConfidence) == 60 && offsetof(NiteUserTrackerFrame, floor) == 64,
              "NiteUserTrackerFrame field offsets (NiTE 2.2)");

constexpr size_t kUserDataSize22 = 664;  // NiTE 2.2: NiteSkeleton 604
constexpr size_t kUserDataSize23 = 668;  // NiTE 2.3: NiteSkeleton 608 (int internalState added)

// The C entry points the helper resolves. niteInitializeUserTrackerByDevice takes an openni::Device*
// (the C++ object of OpenNI.h, whose OniDeviceHandle is at offset 8), not an OniDeviceHandle.
extern "C" {
typedef NiteStatus (*niteInitialize_fn)();
typedef void (*niteShutdown_fn)();
typedef NiteVersion (*niteGetVersion_fn)();
typedef NiteStatus (*niteInitializeUserTrackerByDevice_fn)(void* openniDevice, NiteUserTrackerHandle* handle);
typedef NiteStatus (*niteShutdownUserTracker_fn)(NiteUserTrackerHandle handle);
typedef NiteStatus (*niteReadUserTrackerFrame_fn)(NiteUserTrackerHandle handle, NiteUserTrackerFrame** frame);
typedef NiteStatus (*niteUserTrackerFrameRelease_fn)(NiteUserTrackerHandle handle, NiteUserTrackerFrame* frame);
typedef NiteStatus (*niteStartSkeletonTracking_fn)(NiteUserTrackerHandle handle, NiteUserId id);
typedef NiteStatus (*niteSetSkeletonSmoothing_fn)(NiteUserTrackerHandle handle, float factor);
}

}  // namespace nite2

#endif  // KINECT_MOCAP_NITE2_ABI_H
