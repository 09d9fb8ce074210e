// Downsampled preview images for the viewport: nearest-pixel sampling, because averaging depth across
// a silhouette edge would invent distances that exist nowhere in the scene.
#ifndef KINECT_MOCAP_PREVIEW_H
#define KINECT_MOCAP_PREVIEW_H

#include <cstdint>
#include <vector>

namespace kinect_mocap {

struct PreviewSize {
    int width = 0;
    int height = 0;
};

// The preview size for a source of src_w x src_h at most `max_width` wide (never upsampled), aspect
// kept, at least 1x1.
PreviewSize preview_size(int src_w, int src_h, int max_width);

// `src` rows are `stride_bytes` apart. depth_scale converts the source unit to mm (1 for DEPTH_1_MM,
// 0.1 for DEPTH_100_UM).
std::vector<uint16_t> downsample_depth(const void* src, int src_w, int src_h, int stride_bytes, PreviewSize out,
                                       double depth_scale);

// RGB888 source, 3 bytes per pixel.
std::vector<uint8_t> downsample_rgb(const void* src, int src_w, int src_h, int stride_bytes, PreviewSize out);

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_PREVIEW_H
