#include "raw_recorder.h"

#include <sys/stat.h>

#include "openni_source.h"

namespace kinect_mocap {

namespace {

std::string extended_error() {
    const char* e = oniGetExtendedError();
    std::string s = e ? e : "";
    while (!s.empty() && (s.back() == '\n' || s.back() == ' ')) s.pop_back();
    return s.empty() ? std::string() : " (" + s + ")";
}

}  // namespace

bool RawRecorder::start(OpenNISource& src, const std::string& path, std::string& error) {
    struct stat st{};
    if (::stat(path.c_str(), &st) == 0) {
        error = "--record-oni " + path + ": already exists (a recording is never overwritten)";
        return false;
    }
    // The recorder records frames as its streams deliver them: the streams must run, whether or not
    // the helper itself reads them (with NiTE2, the tracker reads its own depth stream).
    if (!src.start_depth(error) || !src.start_color(error)) return false;
    if (oniCreateRecorder(path.c_str(), &recorder_) != ONI_STATUS_OK || recorder_ == nullptr) {
        recorder_ = nullptr;
        error = "--record-oni " + path + ": OpenNI2 cannot create the recording" + extended_error();
        return false;
    }
    path_ = path;
    // Lossless: the point of the raw recording is tracking it again later, exactly.
    if (oniRecorderAttachStream(recorder_, src.depth(), 0) != ONI_STATUS_OK) {
        error = "--record-oni " + path + ": cannot record the depth stream" + extended_error();
        stop();
        return false;
    }
    streams_ = 1;
    if (src.color() != nullptr) {
        if (oniRecorderAttachStream(recorder_, src.color(), 0) != ONI_STATUS_OK) {
            error = "--record-oni " + path + ": cannot record the colour stream" + extended_error();
            stop();
            return false;
        }
        ++streams_;
    }
    if (oniRecorderStart(recorder_) != ONI_STATUS_OK) {
        error = "--record-oni " + path + ": the recorder did not start" + extended_error();
        stop();
        return false;
    }
    return true;
}

void RawRecorder::stop() {
    if (recorder_ == nullptr) return;
    oniRecorderStop(recorder_);
    oniRecorderDestroy(&recorder_);
    recorder_ = nullptr;
}

}  // namespace kinect_mocap
