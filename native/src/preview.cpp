#include "preview.h"

#include <algorithm>
#include <cstring>

namespace kinect_mocap {

PreviewSize preview_size(int src_w, int src_h, int max_width) {
    PreviewSize s;
    if (src_w <= 0 || src_h <= 0) return s;
    s.width = std::max(1, std::min(src_w, max_width));
    s.height = std::max(1, static_cast<int>((static_cast<long long>(src_h) * s.width + src_w / 2) / src_w));
    return s;
}

namespace {

// Source index of output pixel i: the source pixel under the centre of its cell, floor((i + 0.5) * src / out).
inline int source_index(int i, int out_n, int src_n) {
    return static_cast<int>((2LL * i + 1) * src_n / (2LL * out_n));
}

}  // namespace

std::vector<uint16_t> downsample_depth(const void* src, int src_w, int src_h, int stride_bytes, PreviewSize out,
                                       double depth_scale) {
    std::vector<uint16_t> px(static_cast<size_t>(out.width) * static_cast<size_t>(out.height));
    const uint8_t* base = static_cast<const uint8_t*>(src);
    for (int y = 0; y < out.height; ++y) {
        const int sy = std::clamp(source_index(y, out.height, src_h), 0, src_h - 1);
        const uint8_t* row = base + static_cast<size_t>(sy) * static_cast<size_t>(stride_bytes);
        for (int x = 0; x < out.width; ++x) {
            const int sx = std::clamp(source_index(x, out.width, src_w), 0, src_w - 1);
            uint16_t v;
            std::memcpy(&v, row + 2 * sx, sizeof v);
            px[static_cast<size_t>(y) * static_cast<size_t>(out.width) + static_cast<size_t>(x)] =
                depth_scale == 1.0 ? v : static_cast<uint16_t>(std::min(65535.0, v * depth_scale + 0.5));
        }
    }
    return px;
}

std::vector<uint8_t> downsample_rgb(const void* src, int src_w, int src_h, int stride_bytes, PreviewSize out) {
    std::vector<uint8_t> px(static_cast<size_t>(out.width) * static_cast<size_t>(out.height) * 3);
    const uint8_t* base = static_cast<const uint8_t*>(src);
    for (int y = 0; y < out.height; ++y) {
        const int sy = std::clamp(source_index(y, out.height, src_h), 0, src_h - 1);
        const uint8_t* row = base + static_cast<size_t>(sy) * static_cast<size_t>(stride_bytes);
        for (int x = 0; x < out.width; ++x) {
            const int sx = std::clamp(source_index(x, out.width, src_w), 0, src_w - 1);
            std::memcpy(&px[(static_cast<size_t>(y) * static_cast<size_t>(out.width) + static_cast<size_t>(x)) * 3],
                        row + 3 * sx, 3);
        }
    }
    return px;
}

}  // namespace kinect_mocap
