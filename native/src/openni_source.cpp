#include "openni_source.h"

#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <sys/stat.h>

#include "exit_codes.h"
#include "options.h"

namespace kinect_mocap {

namespace {

std::string extended_error() {
    const char* e = oniGetExtendedError();
    std::string s = e ? e : "";
    while (!s.empty() && (s.back() == '\n' || s.back() == ' ' || s.back() == '\t')) s.pop_back();
    while (!s.empty() && (s.front() == '\n' || s.front() == ' ' || s.front() == '\t')) s.erase(0, 1);
    return s.empty() ? std::string() : " (" + s + ")";
}

}  // namespace

OpenNISource::~OpenNISource() { close(); }

void ONI_CALLBACK_TYPE OpenNISource::on_state(const OniDeviceInfo* info, OniDeviceState state, void* cookie) {
    OpenNISource* self = static_cast<OpenNISource*>(cookie);
    if (state == ONI_DEVICE_STATE_EOF && info != nullptr && self->uri_ == info->uri) self->eof_.store(true);
}

int OpenNISource::open(const Options& opt, std::string& error) {
    if (oniInitialize(ONI_API_VERSION) != ONI_STATUS_OK) {
        error = "OpenNI2 failed to initialise" + extended_error() +
                " (is libopenni2-0 installed with its drivers in /usr/lib/x86_64-linux-gnu/OpenNI2/Drivers?)";
        return kExitRuntime;
    }
    initialized_ = true;

    const char* uri = nullptr;
    if (!opt.oni_path.empty()) {
        struct stat st{};
        if (::stat(opt.oni_path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) {
            error = "bad .oni: no recording file at " + opt.oni_path;
            return kExitBadOni;
        }
        // An absolute path: the helper may change directory for NiTE2's data folder.
        char real[PATH_MAX];
        uri_ = ::realpath(opt.oni_path.c_str(), real) ? real : opt.oni_path;
        is_file_ = true;
        uri = uri_.c_str();
        source_name_ = "oni:" + uri_;
    } else if (opt.device_uri != "any") {
        uri_ = opt.device_uri;
        uri = uri_.c_str();
    }

    if (!is_file_ && uri != nullptr && oniDeviceOpen(uri, &device_) != ONI_STATUS_OK) {
        // Some drivers (OpenNI2's Dummy) open a URI they never list; only a failed open is "no device".
        device_ = nullptr;
        const std::string why = extended_error();
        OniDeviceInfo* list = nullptr;
        int count = 0;
        oniGetDeviceList(&list, &count);
        std::string known;
        for (int i = 0; i < count; ++i) known += std::string(i ? ", " : "") + list[i].uri + " (" + list[i].name + ")";
        oniReleaseDeviceList(list);
        error = "no OpenNI2 device at '" + uri_ + "'" + why +
                (count ? "; devices found: " + known : std::string("; OpenNI2 finds no device at all (is the sensor "
                         "plugged in, and its driver installed? Kinect v1 needs libFreenectDriver.so in OpenNI2's "
                         "Drivers folder)"));
        return kExitNoDevice;
    }
    if (!is_file_ && uri == nullptr) {
        OniDeviceInfo* list = nullptr;
        int count = 0;
        oniGetDeviceList(&list, &count);
        oniReleaseDeviceList(list);
        if (count == 0) {
            error = "no OpenNI2 device found (is the sensor plugged in, and its driver installed? Kinect v1 needs "
                    "libFreenectDriver.so in OpenNI2's Drivers folder)";
            return kExitNoDevice;
        }
    }
    if (device_ == nullptr && oniDeviceOpen(uri, &device_) != ONI_STATUS_OK) {
        device_ = nullptr;
        if (is_file_) {
            error = "bad .oni: OpenNI2 cannot open " + uri_ + " as a recording" + extended_error();
            return kExitBadOni;
        }
        error = std::string("cannot open the first OpenNI2 device") + extended_error();
        return kExitNoDevice;
    }
    OniDeviceInfo info{};
    oniDeviceGetInfo(device_, &info);
    if (!is_file_) {
        uri_ = info.uri;
        source_name_ = std::string("openni2:") + info.uri;
    }
    OniDeviceCallbacks cb{nullptr, nullptr, &OpenNISource::on_state};
    oniRegisterDeviceCallbacks(&cb, this, &callbacks_);

    if (is_file_) {
        // Manual speed with one depth stream is the only mode that delivers every recorded frame, in
        // order, whatever the reader's pace (speed 0 drops frames; depth+colour in manual mode hangs).
        float speed = -1.0f;
        OniBool repeat = 0;
        if (oniDeviceSetProperty(device_, ONI_DEVICE_PROPERTY_PLAYBACK_SPEED, &speed, sizeof speed) != ONI_STATUS_OK ||
            oniDeviceSetProperty(device_, ONI_DEVICE_PROPERTY_PLAYBACK_REPEAT_ENABLED, &repeat, sizeof repeat) !=
                ONI_STATUS_OK) {
            error = "bad .oni: " + uri_ + " opened but does not accept playback control" + extended_error();
            return kExitBadOni;
        }
    }

    if (oniDeviceGetSensorInfo(device_, ONI_SENSOR_DEPTH) == nullptr ||
        oniDeviceCreateStream(device_, ONI_SENSOR_DEPTH, &depth_) != ONI_STATUS_OK) {
        depth_ = nullptr;
        if (is_file_) {
            error = "bad .oni: " + uri_ + " has no depth stream OpenNI2 can play" + extended_error();
            return kExitBadOni;
        }
        error = "the OpenNI2 device " + uri_ + " has no usable depth sensor" + extended_error();
        return kExitNoDevice;
    }
    int size = sizeof depth_mode_;
    oniStreamGetProperty(depth_, ONI_STREAM_PROPERTY_VIDEO_MODE, &depth_mode_, &size);
    if (depth_mode_.pixelFormat != ONI_PIXEL_FORMAT_DEPTH_1_MM && depth_mode_.pixelFormat != ONI_PIXEL_FORMAT_DEPTH_100_UM) {
        error = (is_file_ ? "bad .oni: " : "unsupported device: ") + uri_ + " depth pixel format " +
                std::to_string(depth_mode_.pixelFormat) + " (expected DEPTH_1_MM 100 or DEPTH_100_UM 101)";
        return is_file_ ? kExitBadOni : kExitNoDevice;
    }
    float fov = 0.0f;
    size = sizeof fov;
    if (oniStreamGetProperty(depth_, ONI_STREAM_PROPERTY_HORIZONTAL_FOV, &fov, &size) == ONI_STATUS_OK) hfov_ = fov;
    size = sizeof fov;
    if (oniStreamGetProperty(depth_, ONI_STREAM_PROPERTY_VERTICAL_FOV, &fov, &size) == ONI_STATUS_OK) vfov_ = fov;

    if (!is_file_ && oniDeviceGetSensorInfo(device_, ONI_SENSOR_COLOR) != nullptr) {
        if (oniDeviceCreateStream(device_, ONI_SENSOR_COLOR, &color_) != ONI_STATUS_OK) {
            color_ = nullptr;
            std::fprintf(stderr, "kinect-mocap-helper: warning: colour sensor present but its stream failed%s; "
                                 "streaming without colour previews\n", extended_error().c_str());
        }
    }
    if (is_file_ && oniDeviceGetSensorInfo(device_, ONI_SENSOR_COLOR) != nullptr) {
        std::fprintf(stderr, "kinect-mocap-helper: note: %s also holds colour; playing depth only (OpenNI2's "
                             "manual playback hangs with depth and colour)\n", uri_.c_str());
    }

    apply_mirror(depth_, opt.mirror, "depth");
    if (color_ != nullptr) apply_mirror(color_, opt.mirror, "colour");
    OniBool m = 0;
    size = sizeof m;
    mirrored_ = oniStreamGetProperty(depth_, ONI_STREAM_PROPERTY_MIRRORING, &m, &size) == ONI_STATUS_OK && m != 0;
    if (is_file_ && !opt.mirror.empty() && (opt.mirror == "on") != mirrored_) {
        std::fprintf(stderr, "kinect-mocap-helper: warning: --mirror %s ignored: a recording's mirroring is fixed "
                             "(this one is %s)\n", opt.mirror.c_str(), mirrored_ ? "mirrored" : "not mirrored");
    }
    return kExitOk;
}

void OpenNISource::apply_mirror(OniStreamHandle s, const std::string& mirror, const char* what) {
    if (mirror.empty() || is_file_) return;
    OniBool want = mirror == "on" ? 1 : 0;
    if (oniStreamSetProperty(s, ONI_STREAM_PROPERTY_MIRRORING, &want, sizeof want) != ONI_STATUS_OK) {
        std::fprintf(stderr, "kinect-mocap-helper: warning: the %s stream refused --mirror %s%s\n", what,
                     mirror.c_str(), extended_error().c_str());
    }
}

bool OpenNISource::start_depth(std::string& error) {
    if (depth_started_) return true;   // --record-oni starts it first
    if (oniStreamStart(depth_) != ONI_STATUS_OK) {
        error = "cannot start the depth stream of " + uri_ + extended_error();
        return false;
    }
    depth_started_ = true;
    return true;
}

bool OpenNISource::start_color(std::string& error) {
    if (color_ == nullptr || color_started_) return true;
    if (oniStreamStart(color_) != ONI_STATUS_OK) {
        error = "cannot start the colour stream of " + uri_ + extended_error();
        return false;
    }
    color_started_ = true;
    return true;
}

void OpenNISource::close() {
    // Stop, but destroy nothing: tearing OpenNI2 objects down is where drivers crash (OpenNI2's Dummy
    // driver frees a stream its own thread still reads; Debian's 2.2.0.33 segfaults in oniShutdown
    // now and then after a recording). The helper exits right after this, as it would when killed,
    // and the process exit releases the device; stopping the streams is what the sensor needs.
    if (color_ != nullptr) oniStreamStop(color_);
    if (depth_ != nullptr) oniStreamStop(depth_);
    color_ = depth_ = nullptr;
    if (callbacks_ != nullptr) {
        oniUnregisterDeviceCallbacks(callbacks_);
        callbacks_ = nullptr;
    }
    device_ = nullptr;
    initialized_ = false;
}

}  // namespace kinect_mocap
