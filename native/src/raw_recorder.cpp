#include "raw_recorder.h"

#include <sys/stat.h>

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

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

// The recorder numbers its nodes 1, 2, ... in the order streams are attached.
void RawRecorder::note_cropping(OniStreamHandle stream, int node) {
    OniCropping cropping{};
    int size = sizeof cropping;
    if (oniStreamGetProperty(stream, ONI_STREAM_PROPERTY_CROPPING, &cropping, &size) == ONI_STATUS_OK) return;
    OniVideoMode mode{};
    size = sizeof mode;
    oniStreamGetProperty(stream, ONI_STREAM_PROPERTY_VIDEO_MODE, &mode, &size);
    if (missing_count_ < 2) missing_[missing_count_++] = {node, mode.resolutionX, mode.resolutionY};
}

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
    note_cropping(src.depth(), 1);
    if (src.color() != nullptr) {
        if (oniRecorderAttachStream(recorder_, src.color(), 0) != ONI_STATUS_OK) {
            error = "--record-oni " + path + ": cannot record the colour stream" + extended_error();
            stop();
            return false;
        }
        ++streams_;
        note_cropping(src.color(), 2);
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
    std::string error;
    if (missing_count_ > 0 && !patch_missing_cropping(error))
        std::fprintf(stderr, "kinect-mocap-helper: warning: %s: %s; OpenNI2's player may not play it\n", path_.c_str(),
                     error.c_str());
}

namespace {

constexpr uint32_t kRecordMagic = 0x0052494E;   // "NIR\0"
constexpr uint32_t kIntProperty = 3, kGeneralProperty = 6;
constexpr size_t kFileHeader = 24, kRecordHeader = 28;

struct RecordHeader {
    uint32_t magic, type, node, fields_size, payload_size;
    uint64_t undo;
} __attribute__((packed));
static_assert(sizeof(RecordHeader) == kRecordHeader, "an .oni record header is 28 bytes");

// The property name of a property record at `pos` ("" for other records).
std::string property_name(const std::vector<unsigned char>& f, size_t pos, const RecordHeader& h) {
    if (h.type != kIntProperty && h.type != kGeneralProperty) return "";
    if (pos + kRecordHeader + 4 > f.size()) return "";
    uint32_t len = 0;
    std::memcpy(&len, &f[pos + kRecordHeader], 4);
    if (len == 0 || pos + kRecordHeader + 4 + len > f.size()) return "";
    return std::string(reinterpret_cast<const char*>(&f[pos + kRecordHeader + 4]), len - 1);
}

}  // namespace

// The recorder writes, for each stream, "xnSupportedPixelFormats" (OpenNI 1.x metadata the OpenNI2
// player ignores) followed by "xnPixelFormat" (superseded by the "oniPixelFormat" record after it).
// Those two adjacent records are rewritten as one "xnCropping" record (cropping off, the full frame)
// of exactly their combined size, its name padded with NULs: no other byte of the file moves, so
// every position in it (seek table, undo chain) stays right.
bool RawRecorder::patch_missing_cropping(std::string& error) {
    FILE* fh = std::fopen(path_.c_str(), "r+b");
    if (fh == nullptr) {
        error = "cannot reopen the recording to add its cropping property";
        return false;
    }
    std::vector<unsigned char> f;
    unsigned char buf[1 << 16];
    size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, fh)) > 0) f.insert(f.end(), buf, buf + n);
    int patched = 0;
    for (int m = 0; m < missing_count_; ++m) {
        size_t pos = kFileHeader, formats_at = 0, formats_size = 0;
        bool done = false;
        while (pos + kRecordHeader <= f.size() && !done) {
            RecordHeader h;
            std::memcpy(&h, &f[pos], kRecordHeader);
            if (h.magic != kRecordMagic || h.fields_size < kRecordHeader) break;
            const size_t size = static_cast<size_t>(h.fields_size) + h.payload_size;
            if (static_cast<int>(h.node) == missing_[m].node) {
                const std::string name = property_name(f, pos, h);
                if (name == "xnSupportedPixelFormats" && h.type == kGeneralProperty) {
                    formats_at = pos;
                    formats_size = size;
                } else if (name == "xnPixelFormat" && formats_size > 0 && pos == formats_at + formats_size) {
                    const size_t total = formats_size + size;
                    const uint32_t name_len = static_cast<uint32_t>(total - kRecordHeader - 4 - 4 - 12);
                    if (name_len < 11 || name_len > 80) break;
                    std::vector<unsigned char> rec(total, 0);
                    RecordHeader out{kRecordMagic, kGeneralProperty, h.node, static_cast<uint32_t>(total), 0, 0};
                    std::memcpy(rec.data(), &out, kRecordHeader);
                    std::memcpy(&rec[kRecordHeader], &name_len, 4);
                    std::memcpy(&rec[kRecordHeader + 4], "xnCropping", 10);
                    const uint32_t data_size = 12;
                    std::memcpy(&rec[kRecordHeader + 4 + name_len], &data_size, 4);
                    // XnCropping {XnBool enabled; XnUInt16 x, y, width, height}: off, the whole frame.
                    const uint32_t enabled = 0;
                    const uint16_t box[4] = {0, 0, static_cast<uint16_t>(missing_[m].width),
                                             static_cast<uint16_t>(missing_[m].height)};
                    std::memcpy(&rec[kRecordHeader + 8 + name_len], &enabled, 4);
                    std::memcpy(&rec[kRecordHeader + 12 + name_len], box, 8);
                    if (std::fseek(fh, static_cast<long>(formats_at), SEEK_SET) != 0 ||
                        std::fwrite(rec.data(), 1, total, fh) != total) {
                        error = "cannot write its cropping property";
                        std::fclose(fh);
                        return false;
                    }
                    ++patched;
                    done = true;
                }
            }
            pos += size;
        }
    }
    const bool ok = std::fclose(fh) == 0;
    if (!ok || patched != missing_count_) {
        error = ok ? "its stream records are not laid out as OpenNI2's recorder writes them" : "cannot close it";
        return false;
    }
    return true;
}

}  // namespace kinect_mocap
