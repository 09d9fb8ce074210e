// kinect_mocap capture protocol: the record framing shared by take files (.kmt) and the TCP stream.
//
// The C++ twin of addon/kinect_mocap/core/take.py; the byte layout is specified in
// docs/take_format.md. Header-only, C++11 or later, no dependencies. Every multi-byte value is written
// little-endian byte by byte, so the output is the same on any host.
//
// A stream = encode_header(...) then encode_frame(...) / encode_image(...) records, then
// encode_end(...) when the source stops cleanly.
#ifndef KINECT_MOCAP_PROTOCOL_H
#define KINECT_MOCAP_PROTOCOL_H

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

namespace kinect_mocap {
namespace protocol {

constexpr int kFormatVersion = 1;
constexpr int kJointCount = 15;  // NiTE2's joints, in nite::JointType order

enum RecordType : uint8_t { kHeader = 1, kFrame = 2, kImage = 3, kEnd = 4 };
constexpr uint8_t kHeaderVersion = 1, kFrameVersion = 1, kImageVersion = 1, kEndVersion = 1;

constexpr size_t kRecordHeaderSize = 16;
constexpr size_t kFrameHeaderSize = 48;
constexpr size_t kUserSize = 244;           // without orientations
constexpr size_t kUserSizeOriented = 544;   // with orientations
constexpr uint32_t kMaxPayload = 64u << 20;

constexpr uint16_t kFrameHasFloor = 1;
constexpr uint8_t kUserHasOrientation = 1;

enum SkeletonState : uint8_t { kSkeletonNone = 0, kSkeletonCalibrating = 1, kSkeletonTracked = 2 };
enum ImageKind : uint8_t { kDepth = 1, kColor = 2 };
enum PixelFormat : uint8_t { kDepthU16mm = 1, kRgb8 = 2 };

// CRC-32 as zlib computes it (reflected polynomial 0xEDB88320, init and final XOR 0xFFFFFFFF).
inline uint32_t crc32(const uint8_t* data, size_t n, uint32_t crc = 0) {
    static const std::array<uint32_t, 256> table = [] {
        std::array<uint32_t, 256> t{};
        for (uint32_t i = 0; i < 256; ++i) {
            uint32_t c = i;
            for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
            t[i] = c;
        }
        return t;
    }();
    crc = ~crc;
    for (size_t i = 0; i < n; ++i) crc = table[(crc ^ data[i]) & 0xFFu] ^ (crc >> 8);
    return ~crc;
}

struct UserSkeleton {
    int16_t user_id = 0;
    uint8_t state = kSkeletonNone;
    bool has_orientation = false;
    float positions_mm[kJointCount][3] = {};       // sensor space: X camera's right, Y up, Z away
    float confidence[kJointCount] = {};
    float orientations[kJointCount][4] = {};       // x, y, z, w (used when has_orientation)
    float orientation_confidence[kJointCount] = {};
};

struct SkeletonFrame {
    uint64_t timestamp_us = 0;
    int64_t frame_index = 0;
    bool has_floor = false;
    float floor_confidence = 0.0f;
    float floor_point_mm[3] = {};
    float floor_normal[3] = {};
    std::vector<UserSkeleton> users;
};

namespace detail {

inline void put_u8(std::vector<uint8_t>& b, uint8_t v) { b.push_back(v); }
inline void put_u16(std::vector<uint8_t>& b, uint16_t v) {
    b.push_back(static_cast<uint8_t>(v));
    b.push_back(static_cast<uint8_t>(v >> 8));
}
inline void put_u32(std::vector<uint8_t>& b, uint32_t v) {
    for (int i = 0; i < 4; ++i) b.push_back(static_cast<uint8_t>(v >> (8 * i)));
}
inline void put_u64(std::vector<uint8_t>& b, uint64_t v) {
    for (int i = 0; i < 8; ++i) b.push_back(static_cast<uint8_t>(v >> (8 * i)));
}
inline void put_f32(std::vector<uint8_t>& b, float f) {
    uint32_t v;
    static_assert(sizeof v == sizeof f, "IEEE-754 binary32 float expected");
    std::memcpy(&v, &f, sizeof v);
    put_u32(b, v);
}

// "..." with JSON's escapes; UTF-8 bytes pass through unchanged (valid JSON; Python escapes them instead).
inline std::string json_string(const std::string& s) {
    static const char* hex = "0123456789abcdef";
    std::string out = "\"";
    for (char ch : s) {
        const unsigned char c = static_cast<unsigned char>(ch);
        switch (c) {
            case '"': out += "\\\""; break;
            case '\\': out += "\\\\"; break;
            case '\n': out += "\\n"; break;
            case '\r': out += "\\r"; break;
            case '\t': out += "\\t"; break;
            case '\b': out += "\\b"; break;
            case '\f': out += "\\f"; break;
            default:
                if (c < 0x20) {
                    out += "\\u00";
                    out += hex[c >> 4];
                    out += hex[c & 15];
                } else {
                    out += static_cast<char>(c);
                }
        }
    }
    return out + "\"";
}

}  // namespace detail

// One record: 16-byte header (magic "KM", type, version, length, payload CRC, header CRC) + payload,
// padded to a multiple of 4 with `pad` bytes.
inline std::vector<uint8_t> encode_record(uint8_t type, uint8_t version, std::vector<uint8_t> payload,
                                          uint8_t pad = 0) {
    while (payload.size() % 4) payload.push_back(pad);
    std::vector<uint8_t> out;
    out.reserve(kRecordHeaderSize + payload.size());
    out.push_back('K');
    out.push_back('M');
    detail::put_u8(out, type);
    detail::put_u8(out, version);
    detail::put_u32(out, static_cast<uint32_t>(payload.size()));
    detail::put_u32(out, crc32(payload.data(), payload.size()));
    detail::put_u32(out, crc32(out.data(), 12));
    out.insert(out.end(), payload.begin(), payload.end());
    return out;
}

// `extra_json` must be a JSON object text (default {}); `nominal_fps` is written with enough digits
// to round-trip.
inline std::vector<uint8_t> encode_header(const std::string& source, bool mirrored, double nominal_fps,
                                          const std::string& created_utc,
                                          const std::string& extra_json = "{}") {
    char fps[64];
    std::snprintf(fps, sizeof fps, "%.17g", nominal_fps);
    std::string f = fps;
    if (f.find_first_of(".eEn") == std::string::npos) f += ".0";
    std::string json = "{\"format\":\"kinect_mocap.take\",\"version\":" + std::to_string(kFormatVersion) +
                       ",\"source\":" + detail::json_string(source) +
                       ",\"mirrored\":" + (mirrored ? "true" : "false") + ",\"nominal_fps\":" + f +
                       ",\"created_utc\":" + detail::json_string(created_utc) + ",\"extra\":" + extra_json + "}";
    return encode_record(kHeader, kHeaderVersion, std::vector<uint8_t>(json.begin(), json.end()), ' ');
}

inline std::vector<uint8_t> encode_frame(const SkeletonFrame& f) {
    std::vector<uint8_t> p;
    p.reserve(kFrameHeaderSize + f.users.size() * kUserSizeOriented);
    detail::put_u64(p, f.timestamp_us);
    detail::put_u64(p, static_cast<uint64_t>(f.frame_index));
    detail::put_u16(p, static_cast<uint16_t>(f.users.size()));
    detail::put_u16(p, f.has_floor ? kFrameHasFloor : 0);
    const float nan = std::numeric_limits<float>::quiet_NaN();
    detail::put_f32(p, f.has_floor ? f.floor_confidence : 0.0f);
    for (int k = 0; k < 3; ++k) detail::put_f32(p, f.has_floor ? f.floor_point_mm[k] : nan);
    for (int k = 0; k < 3; ++k) detail::put_f32(p, f.has_floor ? f.floor_normal[k] : nan);
    for (const UserSkeleton& u : f.users) {
        detail::put_u16(p, static_cast<uint16_t>(u.user_id));
        detail::put_u8(p, u.state);
        detail::put_u8(p, u.has_orientation ? kUserHasOrientation : 0);
        for (int j = 0; j < kJointCount; ++j)
            for (int k = 0; k < 3; ++k) detail::put_f32(p, u.positions_mm[j][k]);
        for (int j = 0; j < kJointCount; ++j) detail::put_f32(p, u.confidence[j]);
        if (u.has_orientation) {
            for (int j = 0; j < kJointCount; ++j)
                for (int k = 0; k < 4; ++k) detail::put_f32(p, u.orientations[j][k]);
            for (int j = 0; j < kJointCount; ++j) detail::put_f32(p, u.orientation_confidence[j]);
        }
    }
    return encode_record(kFrame, kFrameVersion, std::move(p));
}

// Depth: `pixels` = width*height uint16 millimetres; colour: width*height*3 bytes RGB. Row-major,
// top row first.
inline std::vector<uint8_t> encode_image(ImageKind kind, uint16_t width, uint16_t height, uint64_t timestamp_us,
                                         const void* pixels) {
    std::vector<uint8_t> p;
    const size_t n = static_cast<size_t>(width) * height;
    p.reserve(16 + n * 3);
    detail::put_u8(p, kind);
    detail::put_u8(p, kind == kDepth ? kDepthU16mm : kRgb8);
    detail::put_u16(p, 0);
    detail::put_u16(p, width);
    detail::put_u16(p, height);
    detail::put_u64(p, timestamp_us);
    if (kind == kDepth) {
        const uint16_t* d = static_cast<const uint16_t*>(pixels);
        for (size_t i = 0; i < n; ++i) detail::put_u16(p, d[i]);
    } else {
        const uint8_t* c = static_cast<const uint8_t*>(pixels);
        p.insert(p.end(), c, c + n * 3);
    }
    return encode_record(kImage, kImageVersion, std::move(p));
}

inline std::vector<uint8_t> encode_end(uint64_t frame_count) {
    std::vector<uint8_t> p;
    detail::put_u64(p, frame_count);
    return encode_record(kEnd, kEndVersion, std::move(p));
}

}  // namespace protocol
}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_PROTOCOL_H
