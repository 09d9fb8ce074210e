// Command line of kinect-mocap-helper.
#ifndef KINECT_MOCAP_OPTIONS_H
#define KINECT_MOCAP_OPTIONS_H

#include <string>

namespace kinect_mocap {

struct Options {
    std::string device_uri;   // --device URI ("any": the first device OpenNI2 finds)
    std::string oni_path;     // --oni PATH
    std::string nite_path;    // --nite PATH_TO_libNiTE2.so (empty: depth previews only)
    std::string host = "127.0.0.1";
    int port = -1;            // 0: any free port (printed on stdout)
    int preview_every = 3;    // one preview per K depth frames; 0: none
    int preview_width = 160;
    std::string mirror;       // "on", "off" or empty (leave the source's setting)
    long long max_frames = 0; // 0: unlimited
    float smoothing = 0.0f;   // NiTE skeleton smoothing 0 (none) .. 1 (frozen); the add-on filters itself
    double stall_seconds = 10.0;
    double speed = 0.0;       // --oni only: 0 as fast as the client reads, S > 0 paced at S x recorded time
    int parent_pid = 0;       // stop cleanly when this process is gone (the launcher died)
    std::string record_oni;   // --record-oni PATH: live devices, raw depth (+colour) to this new .oni
    bool list_devices = false;
};

// Parses argv; on error returns false with a one-line `error`. `help` is set for --help.
bool parse_options(int argc, char** argv, Options& opt, std::string& error, bool& help);

const char* usage_text();

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_OPTIONS_H
