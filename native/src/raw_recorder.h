// --record-oni: the raw depth (and colour) of a live device, written to an .oni by OpenNI2's own
// recorder while the helper streams, so a take can be tracked again later (an .oni written this way
// plays back through the helper with --oni).
#ifndef KINECT_MOCAP_RAW_RECORDER_H
#define KINECT_MOCAP_RAW_RECORDER_H

#include <OniCAPI.h>

#include <string>

namespace kinect_mocap {

class OpenNISource;

class RawRecorder {
public:
    // Creates `path` (refused when it exists), attaches the source's depth stream (and colour when
    // the device has one), starts them and starts recording. False with `error` set on failure.
    bool start(OpenNISource& src, const std::string& path, std::string& error);
    // Stops and destroys the recorder: that is when OpenNI2 writes the file's frame counts and seek
    // tables (a killed helper leaves a file its player may refuse).
    void stop();
    bool active() const { return recorder_ != nullptr; }
    const std::string& path() const { return path_; }
    int streams() const { return streams_; }

private:
    OniRecorderHandle recorder_ = nullptr;
    std::string path_;
    int streams_ = 0;
};

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_RAW_RECORDER_H
