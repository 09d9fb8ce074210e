// ============================================================================================
//  NiTE2 TEST DOUBLE (libFakeNiTE2.so) -- NOT NiTE2, NOT A SKELETON TRACKER.
// ============================================================================================
// NiTE2 is proprietary and in no registry, so the helper's NiTE2 path is tested against this
// stand-in. It exports NiTE2's C functions with exactly the NiTE 2.2 ABI layouts
// (src/nite2_abi.h, static_asserts there) and behaves the way the helper relies on:
//   * niteInitializeUserTrackerByDevice gets an openni::Device* (the C++ object of OpenNI.h), takes
//     the OniDeviceHandle at offset 8, and opens its own depth stream on it, as NiTE2 does;
//   * niteReadUserTrackerFrame reads the next depth frame that the real OpenNI2 delivers and derives
//     a deterministic "skeleton" from that frame's pixels and index (the formula below, repeated in
//     tests/test_native_helper.py), so a test can check that the helper streamed exactly it;
//   * users appear with the NEW flag, stay in skeleton state NONE until the helper calls
//     niteStartSkeletonTracking, then are CALIBRATING for one frame and TRACKED after; the second
//     user is reported LOST once and then disappears.
// It also exports kinect_mocap_nite2_test_double(), which the helper looks for and then logs a
// warning that the skeletons are synthetic, and writes the label into the stream header.
//
// Hangs on request, to test the helper's watchdog (environment variables, read at tracker creation):
//   FAKE_NITE2_HANG_AT_FRAME=N   the N-th niteReadUserTrackerFrame never returns (a hung tracker)
//   FAKE_NITE2_HANG_AT_EOF=1     when no depth frame comes (end of a recording) it never returns,
//                                where the double otherwise reports NITE_STATUS_ERROR after 500 ms
// Build variants (compile definitions), for the helper's failure paths:
//   FAKE_NITE_VERSION_MAJOR / _MINOR   the version niteGetVersion reports (default 2.2)
//   FAKE_NITE_OMIT_START_TRACKING      do not export niteStartSkeletonTracking (a broken library)
//   FAKE_NITE_LAYOUT_23                NiTE 2.3's layout: NiteSkeleton 608 bytes (an int after its
//                                      state), NiteUserData 668; reports version 2.3 (unless
//                                      FAKE_NITE_VERSION_MINOR says otherwise: a library that lies)
#include <OniCAPI.h>

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "nite2_abi.h"

#if defined(FAKE_NITE_LAYOUT_23) && !defined(FAKE_NITE_VERSION_MINOR)
#define FAKE_NITE_VERSION_MINOR 3
#endif
#ifndef FAKE_NITE_VERSION_MAJOR
#define FAKE_NITE_VERSION_MAJOR 2
#endif
#ifndef FAKE_NITE_VERSION_MINOR
#define FAKE_NITE_VERSION_MINOR 2
#endif

using namespace nite2;

namespace {

static_assert(sizeof(NiteSkeletonJoint) == 40 && sizeof(NiteSkeleton) == 604 && sizeof(NiteUserData) == 664 &&
                  sizeof(NiteUserTrackerFrame) == 88,
              "the double must export exactly NiTE 2.2's layouts (offsets: static_asserts in nite2_abi.h)");

#ifdef FAKE_NITE_LAYOUT_23
struct NiteSkeleton23 {
    NiteSkeletonJoint joints[kJointCount];
    int state;
    int internalState;
};
struct NiteUserData23 {
    NiteUserId id;
    NiteBoundingBox boundingBox;
    NitePoint3f centerOfMass;
    int state;
    NiteSkeleton23 skeleton;
    NitePoseData poses[2];
};
static_assert(sizeof(NiteSkeleton23) == 608 && sizeof(NiteUserData23) == kUserDataSize23, "NiTE 2.3 layout");
typedef NiteUserData23 ExportedUserData;
#else
typedef NiteUserData ExportedUserData;
#endif

// The 2.2 struct as filled, in the exported layout (2.3: the extra int after the skeleton state).
void export_user(const NiteUserData& u, ExportedUserData& out) {
#ifdef FAKE_NITE_LAYOUT_23
    std::memcpy(&out, &u, offsetof(NiteUserData, poses));
    out.skeleton.internalState = 0x5a5a5a5a;  // garbage to whoever reads it as poses[0].type
    std::memcpy(out.poses, u.poses, sizeof u.poses);
#else
    out = u;
#endif
}

struct FakeTracker {
    OniStreamHandle depth = nullptr;
    float smoothing = 0.0f;
    // Frame index at which niteStartSkeletonTracking was called per user (-1: never).
    long long started_at[3] = {-1, -1, -1};
    long long frames_read = 0;
    long long hang_at_frame = 0;
    bool hang_at_eof = false;
    NiteUserTrackerFrame frame{};
    ExportedUserData users[2];
    std::vector<NiteUserId> user_map;
    OniFrame* depth_frame = nullptr;
};

// Which users exist in the `n`-th frame read (1-based) and with which flags.
// user 1: from frame 1 on (NEW in frame 1); user 2: NEW in frame 4, LOST in frame 8, gone after.
int user_flags(int user, long long n) {
    if (user == 1) return NITE_USER_STATE_VISIBLE | (n == 1 ? NITE_USER_STATE_NEW : 0);
    if (n < 4 || n > 8) return -1;
    if (n == 8) return NITE_USER_STATE_LOST;
    return NITE_USER_STATE_VISIBLE | (n == 4 ? NITE_USER_STATE_NEW : 0);
}

// The deterministic skeleton of user `id` on an OniFrame: joint j sits on pixel
// (px, py) = ((5*j + 3*id) mod w, (4*j + id) mod h) at that pixel's depth z; x, y are pixel offsets
// from the image centre times 2, shifted by the frame index (x) and user id (y). Confidence 1 where
// z > 0, else 0. Orientation: a rotation of 0.01 * frameIndex * (j + 1) rad about Z.
void fill_user(NiteUserData& u, NiteUserId id, int flags, int skeleton_state, const OniFrame& f) {
    std::memset(&u, 0, sizeof u);
    u.id = id;
    u.state = flags;
    u.skeleton.state = skeleton_state;
    const uint8_t* data = static_cast<const uint8_t*>(f.data);
    for (int j = 0; j < kJointCount; ++j) {
        NiteSkeletonJoint& jt = u.skeleton.joints[j];
        jt.jointType = j;
        const int px = (5 * j + 3 * id) % f.width, py = (4 * j + id) % f.height;
        uint16_t z;
        std::memcpy(&z, data + static_cast<size_t>(py) * static_cast<size_t>(f.stride) + 2 * static_cast<size_t>(px),
                    sizeof z);
        jt.position.x = static_cast<float>(2 * (px - f.width / 2) + f.frameIndex);
        jt.position.y = static_cast<float>(2 * (f.height / 2 - py) + id);
        jt.position.z = static_cast<float>(z);
        jt.positionConfidence = z > 0 ? 1.0f : 0.0f;
        const float half = 0.005f * static_cast<float>(f.frameIndex) * static_cast<float>(j + 1);
        jt.orientation.x = 0.0f;
        jt.orientation.y = 0.0f;
        jt.orientation.z = std::sin(half);
        jt.orientation.w = std::cos(half);
        jt.orientationConfidence = skeleton_state == NITE_SKELETON_TRACKED ? 1.0f : 0.0f;
    }
    u.centerOfMass = u.skeleton.joints[8].position;
    u.boundingBox.min = u.skeleton.joints[13].position;
    u.boundingBox.max = u.skeleton.joints[0].position;
}

int skeleton_state(const FakeTracker& t, int user, long long n) {
    const long long s = t.started_at[user];
    if (s < 0) return NITE_SKELETON_NONE;
    return n == s + 1 ? NITE_SKELETON_CALIBRATING : NITE_SKELETON_TRACKED;
}

void log_line(const char* what) {
    std::fprintf(stderr, "libFakeNiTE2 (NiTE2 TEST DOUBLE, synthetic skeletons): %s\n", what);
    std::fflush(stderr);
}

[[noreturn]] void hang(const char* why) {
    log_line(why);
    for (;;) ::pause();
}

}  // namespace

extern "C" {

__attribute__((visibility("default"))) const char* kinect_mocap_nite2_test_double() {
    return "libFakeNiTE2: kinect_mocap's NiTE2 test double, skeletons derived from depth pixels";
}

__attribute__((visibility("default"))) NiteVersion niteGetVersion() {
    return NiteVersion{FAKE_NITE_VERSION_MAJOR, FAKE_NITE_VERSION_MINOR, 0, 10};
}

__attribute__((visibility("default"))) NiteStatus niteInitialize() {
    log_line("niteInitialize");
    return NITE_STATUS_OK;
}

__attribute__((visibility("default"))) void niteShutdown() { log_line("niteShutdown"); }

__attribute__((visibility("default"))) NiteStatus niteInitializeUserTrackerByDevice(void* openniDevice,
                                                                                    NiteUserTrackerHandle* handle) {
    if (openniDevice == nullptr || handle == nullptr) return NITE_STATUS_ERROR;
    OniDeviceHandle device;
    std::memcpy(&device, static_cast<const char*>(openniDevice) + 8, sizeof device);  // openni::Device::m_device
    FakeTracker* t = new FakeTracker;
    if (oniDeviceCreateStream(device, ONI_SENSOR_DEPTH, &t->depth) != ONI_STATUS_OK ||
        oniStreamStart(t->depth) != ONI_STATUS_OK) {
        log_line("cannot open a depth stream on the device it was given");
        delete t;
        return NITE_STATUS_ERROR;
    }
    const char* hang_frame = std::getenv("FAKE_NITE2_HANG_AT_FRAME");
    const char* hang_eof = std::getenv("FAKE_NITE2_HANG_AT_EOF");
    t->hang_at_frame = hang_frame ? std::atoll(hang_frame) : 0;
    t->hang_at_eof = hang_eof && std::strcmp(hang_eof, "1") == 0;
    log_line("user tracker created on the openni::Device's depth stream");
    *handle = t;
    return NITE_STATUS_OK;
}

__attribute__((visibility("default"))) NiteStatus niteShutdownUserTracker(NiteUserTrackerHandle handle) {
    FakeTracker* t = static_cast<FakeTracker*>(handle);
    if (t == nullptr) return NITE_STATUS_ERROR;
    if (t->depth_frame) oniFrameRelease(t->depth_frame);
    oniStreamStop(t->depth);
    oniStreamDestroy(t->depth);
    delete t;
    return NITE_STATUS_OK;
}

__attribute__((visibility("default"))) NiteStatus niteSetSkeletonSmoothing(NiteUserTrackerHandle handle, float factor) {
    FakeTracker* t = static_cast<FakeTracker*>(handle);
    if (t == nullptr) return NITE_STATUS_ERROR;
    t->smoothing = factor;
    return NITE_STATUS_OK;
}

#ifndef FAKE_NITE_OMIT_START_TRACKING
__attribute__((visibility("default"))) NiteStatus niteStartSkeletonTracking(NiteUserTrackerHandle handle, NiteUserId id) {
    FakeTracker* t = static_cast<FakeTracker*>(handle);
    if (t == nullptr || id < 1 || id > 2) return NITE_STATUS_BAD_USER_ID;
    if (t->started_at[id] < 0) t->started_at[id] = t->frames_read;
    return NITE_STATUS_OK;
}
#endif

__attribute__((visibility("default"))) NiteStatus niteReadUserTrackerFrame(NiteUserTrackerHandle handle,
                                                                           NiteUserTrackerFrame** out) {
    FakeTracker* t = static_cast<FakeTracker*>(handle);
    if (t == nullptr || out == nullptr) return NITE_STATUS_ERROR;
    if (t->hang_at_frame > 0 && t->frames_read + 1 == t->hang_at_frame)
        hang("FAKE_NITE2_HANG_AT_FRAME: niteReadUserTrackerFrame hangs, as a stuck tracker would");
    int idx = -1;
    if (oniWaitForAnyStream(&t->depth, 1, &idx, 500) != ONI_STATUS_OK) {
        if (t->hang_at_eof) hang("FAKE_NITE2_HANG_AT_EOF: no more depth frames, niteReadUserTrackerFrame hangs");
        return NITE_STATUS_ERROR;
    }
    OniFrame* f = nullptr;
    if (oniStreamReadFrame(t->depth, &f) != ONI_STATUS_OK || f == nullptr) return NITE_STATUS_ERROR;
    const long long n = ++t->frames_read;
    NiteUserTrackerFrame& fr = t->frame;
    std::memset(&fr, 0, sizeof fr);
    int count = 0;
    for (int user = 1; user <= 2; ++user) {
        const int flags = user_flags(user, n);
        if (flags < 0) continue;
        NiteUserData u;
        fill_user(u, static_cast<NiteUserId>(user), flags, skeleton_state(*t, user, n), *f);
        export_user(u, t->users[count++]);
    }
    fr.userCount = count;
    fr.pUser = reinterpret_cast<NiteUserData*>(t->users);  // NiTE's pointer type; the stride is the version's
    t->user_map.assign(static_cast<size_t>(f->width) * static_cast<size_t>(f->height), 0);
    fr.userMap.pixels = t->user_map.data();
    fr.userMap.width = f->width;
    fr.userMap.height = f->height;
    fr.userMap.stride = f->width * static_cast<int>(sizeof(NiteUserId));
    fr.pDepthFrame = f;
    fr.timestamp = f->timestamp;
    fr.frameIndex = f->frameIndex;
    // Floor: found on even frame indices only, 1 m below the sensor and sinking 1 mm per frame.
    if (f->frameIndex % 2 == 0) {
        fr.floorConfidence = 0.5f;
        fr.floor.point = NitePoint3f{0.0f, -1000.0f - static_cast<float>(f->frameIndex), 3000.0f};
        fr.floor.normal = NitePoint3f{0.0f, 1.0f, 0.0f};
    }
    t->depth_frame = f;
    *out = &fr;
    return NITE_STATUS_OK;
}

__attribute__((visibility("default"))) NiteStatus niteUserTrackerFrameRelease(NiteUserTrackerHandle handle,
                                                                              NiteUserTrackerFrame* frame) {
    FakeTracker* t = static_cast<FakeTracker*>(handle);
    if (t == nullptr || frame != &t->frame) return NITE_STATUS_ERROR;
    if (t->depth_frame) oniFrameRelease(t->depth_frame);
    t->depth_frame = nullptr;
    return NITE_STATUS_OK;
}

}  // extern "C"
