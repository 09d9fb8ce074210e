#include "options.h"

#include <cerrno>
#include <cstdlib>
#include <cstring>

namespace kinect_mocap {

const char* usage_text() {
    return "usage: kinect-mocap-helper (--device URI | --oni PATH) --port N [--nite PATH_TO_libNiTE2.so]\n"
           "         [--host 127.0.0.1] [--preview-every K] [--preview-width W] [--mirror on|off]\n"
           "         [--max-frames N] [--smoothing F] [--stall-timeout S] [--speed S] [--parent-pid PID]\n"
           "         [--record-oni PATH]\n"
           "       kinect-mocap-helper --list-devices\n"
           "\n"
           "Streams NiTE2 skeletons (15 joints per user, floor plane) and downsampled depth/colour previews\n"
           "to one client over TCP, in the kinect_mocap take/stream format (docs/take_format.md).\n"
           "  --device URI       an OpenNI2 device URI, or 'any' for the first device found\n"
           "  --oni PATH         play an OpenNI2 recording instead (every frame, in order, depth only)\n"
           "  --nite PATH        libNiTE2.so to load at run time; without it only depth previews are sent\n"
           "  --port N           TCP port to listen on (0: a free port); the helper prints\n"
           "                     'LISTENING <host> <port>' on stdout once the source is open\n"
           "  --host H           address to listen on (default 127.0.0.1; keep it on loopback)\n"
           "  --preview-every K  one preview image per K depth frames (default 3; 0: none)\n"
           "  --preview-width W  preview width in pixels (default 160; never upsampled)\n"
           "  --mirror on|off    depth/colour mirroring of a live device (default: the device's setting)\n"
           "  --max-frames N     stop cleanly after N depth frames (default: no limit)\n"
           "  --smoothing F      NiTE skeleton smoothing, 0 none .. 1 frozen (default 0)\n"
           "  --stall-timeout S  exit (code 8) when the driver or NiTE2 blocks for S seconds (default 10)\n"
           "  --speed S          --oni only: 0 (default) as fast as the client reads, S > 0 paced at S times\n"
           "                     the recorded rate; every frame is delivered either way\n"
           "  --record-oni PATH  --device only: also write the raw depth (and colour) to the new .oni PATH\n"
           "                     with OpenNI2's recorder (lossless); it plays back with --oni\n"
           "  --parent-pid PID   stop cleanly when process PID exits (the launcher died: never hold the sensor)\n"
           "Exit codes: 0 clean end, 2 usage, 3 no device, 4 NiTE2 not found, 5 NiTE2 wrong ABI,\n"
           "            6 bad .oni, 7 port in use, 8 runtime failure.\n";
}

namespace {

bool to_long(const char* text, long long lo, long long hi, long long& out) {
    errno = 0;
    char* end = nullptr;
    const long long v = std::strtoll(text, &end, 10);
    if (errno != 0 || end == text || *end != '\0' || v < lo || v > hi) return false;
    out = v;
    return true;
}

bool to_double(const char* text, double lo, double hi, double& out) {
    errno = 0;
    char* end = nullptr;
    const double v = std::strtod(text, &end);
    if (errno != 0 || end == text || *end != '\0' || !(v >= lo && v <= hi)) return false;
    out = v;
    return true;
}

}  // namespace

bool parse_options(int argc, char** argv, Options& opt, std::string& error, bool& help) {
    help = false;
    for (int i = 1; i < argc; ++i) {
        const std::string a = argv[i];
        if (a == "--help" || a == "-h") {
            help = true;
            return true;
        }
        if (a == "--list-devices") {
            opt.list_devices = true;
            continue;
        }
        if (i + 1 >= argc) {
            error = a.rfind("--", 0) == 0 ? a + " needs a value" : "unexpected argument '" + a + "'";
            return false;
        }
        const char* v = argv[++i];
        long long n = 0;
        double d = 0;
        if (a == "--device") {
            opt.device_uri = v;
        } else if (a == "--oni") {
            opt.oni_path = v;
        } else if (a == "--nite") {
            opt.nite_path = v;
        } else if (a == "--host") {
            opt.host = v;
        } else if (a == "--port") {
            if (!to_long(v, 0, 65535, n)) {
                error = std::string("--port: expected an integer 0..65535, got '") + v + "'";
                return false;
            }
            opt.port = static_cast<int>(n);
        } else if (a == "--preview-every") {
            if (!to_long(v, 0, 1000000, n)) {
                error = std::string("--preview-every: expected an integer >= 0, got '") + v + "'";
                return false;
            }
            opt.preview_every = static_cast<int>(n);
        } else if (a == "--preview-width") {
            if (!to_long(v, 1, 4096, n)) {
                error = std::string("--preview-width: expected an integer 1..4096, got '") + v + "'";
                return false;
            }
            opt.preview_width = static_cast<int>(n);
        } else if (a == "--mirror") {
            opt.mirror = v;
            if (opt.mirror != "on" && opt.mirror != "off") {
                error = std::string("--mirror: expected 'on' or 'off', got '") + v + "'";
                return false;
            }
        } else if (a == "--max-frames") {
            if (!to_long(v, 0, (1LL << 62), n)) {
                error = std::string("--max-frames: expected an integer >= 0, got '") + v + "'";
                return false;
            }
            opt.max_frames = n;
        } else if (a == "--smoothing") {
            if (!to_double(v, 0.0, 1.0, d)) {
                error = std::string("--smoothing: expected a number 0..1, got '") + v + "'";
                return false;
            }
            opt.smoothing = static_cast<float>(d);
        } else if (a == "--stall-timeout") {
            if (!to_double(v, 0.5, 3600.0, d)) {
                error = std::string("--stall-timeout: expected seconds 0.5..3600, got '") + v + "'";
                return false;
            }
            opt.stall_seconds = d;
        } else if (a == "--parent-pid") {
            if (!to_long(v, 1, 1LL << 30, n)) {
                error = std::string("--parent-pid: expected a process id, got '") + v + "'";
                return false;
            }
            opt.parent_pid = static_cast<int>(n);
        } else if (a == "--record-oni") {
            opt.record_oni = v;
            if (opt.record_oni.empty()) {
                error = "--record-oni: expected a file path";
                return false;
            }
        } else if (a == "--speed") {
            if (!to_double(v, 0.0, 100.0, d)) {
                error = std::string("--speed: expected a number 0..100, got '") + v + "'";
                return false;
            }
            opt.speed = d;
        } else {
            error = "unknown option '" + a + "'";
            return false;
        }
    }
    if (opt.list_devices) return true;
    if (opt.device_uri.empty() == opt.oni_path.empty()) {
        error = "give exactly one of --device URI or --oni PATH";
        return false;
    }
    if (opt.speed > 0 && opt.oni_path.empty()) {
        error = "--speed applies to --oni recordings only";
        return false;
    }
    if (!opt.record_oni.empty() && opt.device_uri.empty()) {
        error = "--record-oni applies to --device sources only (a recording is already one)";
        return false;
    }
    if (opt.port < 0) {
        error = "--port N is required";
        return false;
    }
    return true;
}

}  // namespace kinect_mocap
