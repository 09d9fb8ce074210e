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
    void stop();   // then patches the file if needed (see patch_missing_cropping); warnings on stderr
    bool active() const { return recorder_ != nullptr; }
    const std::string& path() const { return path_; }
    int streams() const { return streams_; }

private:
    // OpenNI2's recorder writes a stream's cropping property only when its driver has one, and the
    // file player drops every frame of a stream without it (PlayerStream::OnNewDataCallback).
    // Drivers without cropping (OpenNI2's Dummy) get it written into the file afterwards, in place.
    bool patch_missing_cropping(std::string& error);
    void note_cropping(OniStreamHandle stream, int node);

    OniRecorderHandle recorder_ = nullptr;
    struct Missing { int node; int width, height; };
    Missing missing_[2] = {{0, 0, 0}, {0, 0, 0}};
    int missing_count_ = 0;
    std::string path_;
    int streams_ = 0;
};

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_RAW_RECORDER_H
