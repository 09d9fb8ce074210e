// The OpenNI2 side of the helper: a live device or an .oni recording, its depth stream (and colour on
// a live device), end-of-file detection.
#ifndef KINECT_MOCAP_OPENNI_SOURCE_H
#define KINECT_MOCAP_OPENNI_SOURCE_H

#include <OniCAPI.h>

#include <atomic>
#include <limits>
#include <string>

namespace kinect_mocap {

struct Options;

class OpenNISource {
public:
    OpenNISource() = default;
    ~OpenNISource();
    OpenNISource(const OpenNISource&) = delete;
    OpenNISource& operator=(const OpenNISource&) = delete;

    // oniInitialize + open the device or file + create (not start) its streams. Returns kExitOk or
    // kExitNoDevice / kExitBadOni / kExitRuntime with `error` set.
    int open(const Options& opt, std::string& error);

    // Start the helper's own depth stream (preview-only mode; with NiTE2 the tracker reads its own).
    bool start_depth(std::string& error);
    bool start_color(std::string& error);

    OniDeviceHandle device() const { return device_; }
    OniStreamHandle depth() const { return depth_; }
    OniStreamHandle color() const { return color_; }
    bool is_file() const { return is_file_; }
    const std::string& source_name() const { return source_name_; }
    OniVideoMode depth_mode() const { return depth_mode_; }
    bool mirrored() const { return mirrored_; }
    float hfov() const { return hfov_; }
    float vfov() const { return vfov_; }

    // Set by OpenNI2's device-state callback when a recording played to its end.
    bool at_eof() const { return eof_.load(); }

    // Stop the streams before the process exits (see the .cpp for why nothing is destroyed).
    void close();

private:
    static void ONI_CALLBACK_TYPE on_state(const OniDeviceInfo* info, OniDeviceState state, void* cookie);
    void apply_mirror(OniStreamHandle s, const std::string& mirror, const char* what);

    bool initialized_ = false;
    OniDeviceHandle device_ = nullptr;
    OniStreamHandle depth_ = nullptr;
    OniStreamHandle color_ = nullptr;
    OniCallbackHandle callbacks_ = nullptr;
    bool is_file_ = false;
    bool depth_started_ = false, color_started_ = false;
    std::string source_name_;
    std::string uri_;
    OniVideoMode depth_mode_{};
    bool mirrored_ = false;
    float hfov_ = std::numeric_limits<float>::quiet_NaN(), vfov_ = std::numeric_limits<float>::quiet_NaN();  // NaN: unknown
    std::atomic<bool> eof_{false};
};

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_OPENNI_SOURCE_H
