// Cross-language test vector: writes a small stream with kinect_mocap_protocol.h; the Python reader
// (tests/test_take.py::test_native_header_writes_what_python_reads) decodes it and compares every
// value with the same formulas below, and every frame record byte for byte with Python's encoder.
//
//   g++ -std=c++17 -Wall -Wextra -Wpedantic -Wconversion -Wsign-conversion -Werror
//       -I native/include native/tests/write_stream.cpp -o write_stream
//   ./write_stream OUT.kmt
#include "kinect_mocap_protocol.h"

#include <cstdio>
#include <vector>

namespace p = kinect_mocap::protocol;

static void put(std::FILE* f, const std::vector<uint8_t>& record) {
    std::fwrite(record.data(), 1, record.size(), f);
}

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: %s OUT.kmt\n", argv[0]);
        return 2;
    }
    std::FILE* out = std::fopen(argv[1], "wb");
    if (!out) {
        std::perror(argv[1]);
        return 1;
    }
    put(out, p::encode_header("native-test-vector \"quoted\"\n", true, 29.97, "2026-12-13T00:00:00Z",
                              "{\"helper\":\"write_stream\",\"n\":3}"));
    for (int k = 0; k < 3; ++k) {
        p::SkeletonFrame frame;
        frame.timestamp_us = UINT64_C(1000000000000) + UINT64_C(33333) * static_cast<uint64_t>(k);
        frame.frame_index = 7 + 2 * k;
        if (k != 1) {
            frame.has_floor = true;
            frame.floor_confidence = 0.75f;
            const float point[3] = {0.0f, -1000.5f, 2500.0f}, normal[3] = {0.0f, 1.0f, 0.0f};
            for (int a = 0; a < 3; ++a) {
                frame.floor_point_mm[a] = point[a];
                frame.floor_normal[a] = normal[a];
            }
        }
        p::UserSkeleton user;
        user.user_id = 1;
        user.state = p::kSkeletonTracked;
        for (int j = 0; j < p::kJointCount; ++j) {
            for (int a = 0; a < 3; ++a) user.positions_mm[j][a] = static_cast<float>(100 * j + 10 * a + k) + 0.25f;
            user.confidence[j] = 0.5f * static_cast<float>(j % 3);
        }
        frame.users.push_back(user);
        if (k == 1) {
            p::UserSkeleton second;
            second.user_id = -2;
            second.state = p::kSkeletonCalibrating;
            second.has_orientation = true;
            for (int j = 0; j < p::kJointCount; ++j) {
                for (int a = 0; a < 3; ++a) second.positions_mm[j][a] = static_cast<float>(-j - a);
                second.confidence[j] = 1.0f;
                const float even[4] = {0.5f, -0.5f, 0.5f, 0.5f}, odd[4] = {0.0f, 0.0f, 0.0f, 1.0f};
                for (int c = 0; c < 4; ++c) second.orientations[j][c] = (j % 2 == 0) ? even[c] : odd[c];
                second.orientation_confidence[j] = static_cast<float>(j % 2);
            }
            frame.users.push_back(second);
        }
        put(out, p::encode_frame(frame));
        if (k == 0) {
            uint16_t depth[12];
            for (int i = 0; i < 12; ++i) depth[i] = static_cast<uint16_t>(1000 + i);
            put(out, p::encode_image(p::kDepth, 4, 3, frame.timestamp_us + 1, depth));
            uint8_t rgb[12];
            for (int i = 0; i < 12; ++i) rgb[i] = static_cast<uint8_t>(10 * (i / 3) + i % 3);
            put(out, p::encode_image(p::kColor, 2, 2, frame.timestamp_us + 2, rgb));
        }
        if (k == 1) {
            const char future[] = "a record type from a newer writer";
            put(out, p::encode_record(99, 3, std::vector<uint8_t>(future, future + sizeof future - 1)));
        }
    }
    put(out, p::encode_end(3));
    return std::fclose(out) == 0 ? 0 : 1;
}
