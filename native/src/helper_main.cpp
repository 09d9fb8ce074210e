// kinect-mocap-helper: OpenNI2 (+ NiTE2, loaded at run time) -> the kinect_mocap stream on TCP.
//
// Its own process so that a driver crash or hang never blocks Blender: Blender only ever reads a
// socket. Order of work: parse options, listen (fail fast if the port is taken), load NiTE2 (check
// its ABI), open the source, print "LISTENING <host> <port>" on stdout, wait for the one client,
// then stream: header record, frame/image records, end record when the source ends or we are told
// to stop. A watchdog thread ends the process if the driver or NiTE2 blocks (see --stall-timeout).
#include <OniCAPI.h>
#include <OpenNI.h>

#include <signal.h>
#include <sys/types.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <string>
#include <thread>
#include <vector>

#include "exit_codes.h"
#include "kinect_mocap_protocol.h"
#include "nite_frame.h"
#include "nite_loader.h"
#include "openni_source.h"
#include "options.h"
#include "preview.h"
#include "raw_recorder.h"
#include "stream_server.h"

namespace km = kinect_mocap;
namespace proto = kinect_mocap::protocol;

namespace {

constexpr const char* kHelperVersion = "0.1.0";

std::atomic<bool> g_stop{false};
extern "C" void on_signal(int) { g_stop.store(true); }

void say(const char* fmt, const std::string& a = std::string(), const std::string& b = std::string()) {
    std::fprintf(stderr, "kinect-mocap-helper: ");
    std::fprintf(stderr, fmt, a.c_str(), b.c_str());
    std::fprintf(stderr, "\n");
    std::fflush(stderr);
}

int fail(int code, const std::string& message) {
    std::fprintf(stderr, "kinect-mocap-helper: error: %s\n", message.c_str());
    std::fflush(stderr);
    return code;
}

// Once OpenNI2 is initialised every exit is an _exit: its static teardown can crash (see main).
[[noreturn]] void die(int code, const std::string& message) {
    fail(code, message);
    std::fflush(stdout);
    _exit(code);
}

int64_t now_ms() {
    return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now().time_since_epoch())
        .count();
}

std::string utc_now() {
    char buf[32];
    const std::time_t t = std::time(nullptr);
    std::tm tm{};
    gmtime_r(&t, &tm);
    std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
    return buf;
}

std::string json_number(double v) {
    if (!std::isfinite(v)) return "null";
    char buf[40];
    std::snprintf(buf, sizeof buf, "%.9g", v);
    return buf;
}

// Time spent inside a driver or NiTE2 call, for the watchdog: 0 when outside.
std::atomic<int64_t> g_in_driver_since{0};
struct DriverCall {
    DriverCall() { g_in_driver_since.store(now_ms()); }
    ~DriverCall() { g_in_driver_since.store(0); }
};
// Set while OpenNI2's recorder closes the raw .oni: flushing it takes seconds on a busy disk, which is not a
// hung driver, so the watchdog allows it this long (under the Blender side's 30 s for the same wait).
std::atomic<bool> g_closing_recorder{false};
constexpr double kRecorderCloseSeconds = 25.0;

struct Streamer {
    km::StreamServer& server;
    const km::Options& opt;
    long long depth_frames = 0;
    long long color_frames = 0;
    std::atomic<uint64_t> skeleton_frames{0};  // read by the watchdog for its end record
    bool client_left = false;
    int64_t pace_start_ms = -1;
    uint64_t pace_start_ts = 0;

    // --speed S: hold each recorded frame until its time (S x the recording's clock) has come. The
    // player itself stays in manual mode, so pacing never drops a frame.
    void pace(uint64_t timestamp_us) {
        if (opt.speed <= 0) return;
        if (pace_start_ms < 0) {
            pace_start_ms = now_ms();
            pace_start_ts = timestamp_us;
            return;
        }
        const double due = static_cast<double>(pace_start_ms) +
                           static_cast<double>(timestamp_us - pace_start_ts) / 1000.0 / opt.speed;
        while (!g_stop.load() && static_cast<double>(now_ms()) < due) {
            const double left = due - static_cast<double>(now_ms());
            std::this_thread::sleep_for(std::chrono::milliseconds(static_cast<int64_t>(left < 50 ? left + 1 : 50)));
        }
    }

    void send(const std::vector<uint8_t>& rec) {
        if (!client_left && !server.send_record(rec)) client_left = true;
    }

    void depth_preview(const OniFrame* f) {
        if (opt.preview_every <= 0 || f == nullptr || f->data == nullptr) return;
        if ((depth_frames - 1) % opt.preview_every != 0) return;
        const km::PreviewSize size = km::preview_size(f->width, f->height, opt.preview_width);
        if (size.width == 0) return;
        const double scale = f->videoMode.pixelFormat == ONI_PIXEL_FORMAT_DEPTH_100_UM ? 0.1 : 1.0;
        const int stride = f->stride > 0 ? f->stride : f->width * 2;
        const std::vector<uint16_t> px = km::downsample_depth(f->data, f->width, f->height, stride, size, scale);
        send(proto::encode_image(proto::kDepth, static_cast<uint16_t>(size.width), static_cast<uint16_t>(size.height),
                                 f->timestamp, px.data()));
    }

    void color_preview(const OniFrame* f) {
        ++color_frames;
        if (opt.preview_every <= 0 || f == nullptr || f->data == nullptr) return;
        if ((color_frames - 1) % opt.preview_every != 0) return;
        if (f->videoMode.pixelFormat != ONI_PIXEL_FORMAT_RGB888) return;  // previews are RGB8 only
        const km::PreviewSize size = km::preview_size(f->width, f->height, opt.preview_width);
        if (size.width == 0) return;
        const int stride = f->stride > 0 ? f->stride : f->width * 3;
        const std::vector<uint8_t> px = km::downsample_rgb(f->data, f->width, f->height, stride, size);
        send(proto::encode_image(proto::kColor, static_cast<uint16_t>(size.width), static_cast<uint16_t>(size.height),
                                 f->timestamp, px.data()));
    }

    void poll_color(OniStreamHandle color) {
        if (color == nullptr) return;
        int idx = -1;
        DriverCall in_driver;
        if (oniWaitForAnyStream(&color, 1, &idx, 0) != ONI_STATUS_OK) return;
        OniFrame* f = nullptr;
        if (oniStreamReadFrame(color, &f) == ONI_STATUS_OK && f != nullptr) {
            color_preview(f);
            oniFrameRelease(f);
        }
    }
};

// What ended the stream, for the final message and exit code.
struct Ending {
    int code = km::kExitOk;
    std::string why;
    bool send_end = true;  // a clean end: tell the client with an end record
};

Ending run_preview_only(km::OpenNISource& src, Streamer& st) {
    std::string err;
    if (!src.start_depth(err) || !src.start_color(err)) return {km::kExitRuntime, err, false};
    OniStreamHandle depth = src.depth();
    int64_t waiting_since = now_ms();
    while (!g_stop.load()) {
        int idx = -1;
        OniStatus rc;
        {
            DriverCall in_driver;
            rc = oniWaitForAnyStream(&depth, 1, &idx, 250);
        }
        if (rc != ONI_STATUS_OK) {
            if (src.is_file() && (src.at_eof() || now_ms() - waiting_since > 1500)) {
                if (st.depth_frames == 0) return {km::kExitBadOni, "bad .oni: no playable depth frame in " + src.source_name(), false};
                return {km::kExitOk, "end of the recording", true};
            }
            if (!src.is_file() && now_ms() - waiting_since > static_cast<int64_t>(st.opt.stall_seconds * 1000))
                return {km::kExitRuntime, "the depth stream delivered nothing for " + json_number(st.opt.stall_seconds) + " s", false};
        } else {
            OniFrame* f = nullptr;
            OniStatus read;
            {
                DriverCall in_driver;
                read = oniStreamReadFrame(depth, &f);
            }
            if (read == ONI_STATUS_OK && f != nullptr) {
                st.pace(f->timestamp);
                waiting_since = now_ms();
                ++st.depth_frames;
                st.depth_preview(f);
                oniFrameRelease(f);
            }
        }
        st.poll_color(src.color());
        if (st.client_left || st.server.client_gone()) return {km::kExitOk, "the client disconnected", false};
        if (st.opt.max_frames > 0 && st.depth_frames >= st.opt.max_frames) return {km::kExitOk, "--max-frames reached", true};
    }
    return {km::kExitOk, "stopped by a signal", true};
}

Ending run_tracking(km::OpenNISource& src, km::NiteApi& nite, nite2::NiteUserTrackerHandle tracker, Streamer& st) {
    std::string err;
    if (!src.start_color(err)) return {km::kExitRuntime, err, false};
    int64_t waiting_since = now_ms();
    std::vector<nite2::NiteUserId> new_users;
    while (!g_stop.load()) {
        nite2::NiteUserTrackerFrame* frame = nullptr;
        nite2::NiteStatus rc;
        {
            DriverCall in_driver;
            rc = nite.read_user_tracker_frame(tracker, &frame);
        }
        if (rc != nite2::NITE_STATUS_OK || frame == nullptr) {
            if (src.is_file() && (src.at_eof() || now_ms() - waiting_since > 1500)) {
                if (st.depth_frames == 0) return {km::kExitBadOni, "bad .oni: NiTE2 got no depth frame from " + src.source_name(), false};
                return {km::kExitOk, "end of the recording", true};
            }
            if (now_ms() - waiting_since > static_cast<int64_t>(st.opt.stall_seconds * 1000))
                return {km::kExitRuntime, "NiTE2 delivered no frame for " + json_number(st.opt.stall_seconds) + " s", false};
            std::this_thread::sleep_for(std::chrono::milliseconds(5));
        } else {
            st.pace(frame->timestamp);
            waiting_since = now_ms();
            ++st.depth_frames;
            new_users.clear();
            const proto::SkeletonFrame out = km::to_protocol_frame(*frame, nite.user_stride, new_users);
            // Checked on every frame (a few compares per user): a library whose layout is not its
            // version's would otherwise stream garbage that looks like data.
            const std::string wrong = km::check_layout(*frame, nite.user_stride);
            if (!wrong.empty()) {
                nite.user_tracker_frame_release(tracker, frame);
                return {km::kExitNiteAbi, "NiTE2 ABI mismatch: " + wrong + " (the struct layout of " + nite.path +
                                              " is not NiTE " + nite.version_string() + "'s)", false};
            }
            st.send(proto::encode_frame(out));
            ++st.skeleton_frames;
            st.depth_preview(static_cast<const OniFrame*>(frame->pDepthFrame));
            for (nite2::NiteUserId id : new_users) {
                DriverCall in_driver;
                if (nite.start_skeleton_tracking(tracker, id) != nite2::NITE_STATUS_OK)
                    say("warning: NiTE2 refused to start tracking user %s", std::to_string(id));
            }
            {
                DriverCall in_driver;
                nite.user_tracker_frame_release(tracker, frame);
            }
        }
        st.poll_color(src.color());
        if (st.client_left || st.server.client_gone()) return {km::kExitOk, "the client disconnected", false};
        if (st.opt.max_frames > 0 && st.depth_frames >= st.opt.max_frames) return {km::kExitOk, "--max-frames reached", true};
    }
    return {km::kExitOk, "stopped by a signal", true};
}

// Set once the stream is over and the helper is releasing the driver: the exit code to leave with
// if that release blocks.
std::atomic<int> g_tearing_down_code{-1};

// Ends the process when a driver or NiTE2 call blocks: after --stall-timeout with a stall code, and
// within 2 s once we are stopping anyway (signal, end of file, teardown), then with an end record.
void watchdog(km::StreamServer& server, const km::OpenNISource& src, const km::Options& opt,
              const std::atomic<uint64_t>& frames_sent, const std::atomic<bool>& done) {
    while (!done.load()) {
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
        const int64_t since = g_in_driver_since.load();
        if (since == 0) continue;
        const int64_t blocked = now_ms() - since;
        const int teardown = g_tearing_down_code.load();
        if ((g_stop.load() || src.at_eof() || teardown >= 0) && blocked > 2000) {
            if (teardown < 0) server.send_record(proto::encode_end(frames_sent.load()));
            server.close_client();
            std::fprintf(stderr, "kinect-mocap-helper: %s while the driver was blocked; exiting without waiting for it\n",
                         teardown >= 0 ? "shutting down" : g_stop.load() ? "stopped" : "end of the recording");
            std::fflush(stderr);
            _exit(teardown >= 0 ? teardown : km::kExitOk);
        }
        const bool closing = g_closing_recorder.load();
        const double limit_s = closing ? std::max(opt.stall_seconds, kRecorderCloseSeconds) : opt.stall_seconds;
        if (blocked > static_cast<int64_t>(limit_s * 1000)) {
            if (closing)
                std::fprintf(stderr, "kinect-mocap-helper: error: the raw recording did not close within %.1f s; giving "
                                     "up (exit %d). Check the disk it is written to.\n",
                             static_cast<double>(blocked) / 1000.0, km::kExitRuntime);
            else
                std::fprintf(stderr, "kinect-mocap-helper: error: the driver or NiTE2 has been blocked for %.1f s; "
                                     "giving up (exit %d). Replug the sensor or check its driver.\n",
                             static_cast<double>(blocked) / 1000.0, km::kExitRuntime);
            std::fflush(stderr);
            server.close_client();
            _exit(km::kExitRuntime);
        }
    }
}

int list_devices() {
    if (oniInitialize(ONI_API_VERSION) != ONI_STATUS_OK) return fail(km::kExitRuntime, "OpenNI2 failed to initialise");
    OniDeviceInfo* list = nullptr;
    int count = 0;
    oniGetDeviceList(&list, &count);
    for (int i = 0; i < count; ++i) {
        std::printf("{\"uri\":%s,\"vendor\":%s,\"name\":%s,\"usb_vendor_id\":%u,\"usb_product_id\":%u}\n",
                    proto::detail::json_string(list[i].uri).c_str(), proto::detail::json_string(list[i].vendor).c_str(),
                    proto::detail::json_string(list[i].name).c_str(), list[i].usbVendorId, list[i].usbProductId);
    }
    oniReleaseDeviceList(list);
    std::fflush(stdout);
    _exit(count > 0 ? km::kExitOk : km::kExitNoDevice);  // no oniShutdown: see OpenNISource::close
}

}  // namespace

int main(int argc, char** argv) {
    km::Options opt;
    std::string error;
    bool help = false;
    if (!km::parse_options(argc, argv, opt, error, help)) {
        std::fprintf(stderr, "kinect-mocap-helper: error: %s\n%s", error.c_str(), km::usage_text());
        return km::kExitUsage;
    }
    if (help) {
        std::fputs(km::usage_text(), stdout);
        return km::kExitOk;
    }
    if (opt.list_devices) return list_devices();
    if (!opt.record_oni.empty() && access(opt.record_oni.c_str(), F_OK) == 0) {
        std::fprintf(stderr, "kinect-mocap-helper: error: --record-oni %s: already exists (a recording is never "
                             "overwritten)\n", opt.record_oni.c_str());
        return km::kExitUsage;
    }

    struct sigaction sa{};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, nullptr);
    sigaction(SIGINT, &sa, nullptr);
    std::signal(SIGPIPE, SIG_IGN);

    if (opt.host != "127.0.0.1" && opt.host != "localhost" && opt.host != "::1")
        say("warning: listening on %s, beyond loopback: anyone who can reach it can read the stream", opt.host);
    km::StreamServer server;
    if (!server.listen_on(opt.host, opt.port, error)) {
        return fail(km::kExitPortInUse, error + " (another helper or program is using that port: pick another --port)");
    }

    // The launcher (Blender) may die without a word; the helper must not then hold the sensor, or
    // wait for a client forever. Polled, not PR_SET_PDEATHSIG: that fires when the launching
    // *thread* ends, which in Blender may be any worker thread.
    if (opt.parent_pid > 0) {
        // Our own parent: its death re-parents us at once (a zombie still answers kill(pid, 0)).
        const bool is_parent = ::getppid() == opt.parent_pid;
        std::thread([pid = opt.parent_pid, is_parent] {
            while (!g_stop.load()) {
                if (is_parent ? ::getppid() != pid : (::kill(pid, 0) != 0 && errno == ESRCH)) {
                    std::fprintf(stderr, "kinect-mocap-helper: parent process %d exited: stopping\n", pid);
                    std::fflush(stderr);
                    g_stop.store(true);
                    return;
                }
                std::this_thread::sleep_for(std::chrono::milliseconds(200));
            }
        }).detach();
    }

    km::NiteApi nite;
    if (!opt.nite_path.empty()) {
        const int rc = km::load_nite(opt.nite_path, nite, error);
        if (rc != km::kExitOk) return fail(rc, error);
        if (!nite.warning.empty()) say("warning: %s", nite.warning);
        if (!nite.test_double_label.empty())
            say("WARNING: %s is a NiTE2 TEST DOUBLE (%s): its skeletons are synthetic, not tracking",
                opt.nite_path, nite.test_double_label);
        else
            say("loaded NiTE %s from %s", nite.version_string(), opt.nite_path);
    } else {
        say("no --nite given: streaming depth previews only (no skeletons); give --nite PATH_TO_libNiTE2.so to track");
    }

    km::OpenNISource src;
    {
        const int rc = src.open(opt, error);
        if (rc != km::kExitOk) die(rc, error);
    }

    nite2::NiteUserTrackerHandle tracker = nullptr;
    // openni::Device is the C++ object NiTE2 takes (m_device at offset 8): a non-owning wrapper of our handle.
    static_assert(sizeof(openni::Device) == 1040, "openni::Device layout differs from the one NiTE 2.2 was built against");
    openni::Device device_object(src.device());
    {
        OniDeviceHandle inside;
        std::memcpy(&inside, reinterpret_cast<const char*>(&device_object) + 8, sizeof inside);
        if (inside != src.device()) die(km::kExitRuntime, "openni::Device does not hold its handle at offset 8");
    }
    if (nite.library != nullptr) {
        // NiTE2 looks for its NiTE2/ data folder in the working directory: run from the library's folder if it has one.
        const std::string dir = opt.nite_path.substr(0, opt.nite_path.find_last_of('/') == std::string::npos
                                                            ? 0 : opt.nite_path.find_last_of('/'));
        if (!dir.empty() && access((dir + "/NiTE2").c_str(), F_OK) == 0 && chdir(dir.c_str()) == 0)
            say("working directory %s (NiTE2 data folder)", dir);
        if (nite.initialize() != nite2::NITE_STATUS_OK) die(km::kExitRuntime, "niteInitialize failed");
        if (nite.init_user_tracker_by_device(&device_object, &tracker) != nite2::NITE_STATUS_OK || tracker == nullptr)
            die(km::kExitRuntime, "NiTE2 could not create a user tracker on " + src.source_name() +
                                              " (a NiTE2 licence/data folder problem, or a depth mode NiTE2 does not accept)");
        nite.set_skeleton_smoothing(tracker, opt.smoothing);
    }

    std::printf("LISTENING %s %d\n", opt.host.c_str(), server.port());
    std::fflush(stdout);
    say("listening on %s, waiting for the client", opt.host + ":" + std::to_string(server.port()));

    Ending end;
    std::atomic<bool> done{false};
    Streamer st{server, opt};
    std::thread dog(watchdog, std::ref(server), std::cref(src), std::cref(opt), std::cref(st.skeleton_frames),
                    std::cref(done));
    if (!server.accept_client(g_stop, error)) {
        end = {g_stop.load() ? km::kExitOk : km::kExitRuntime, g_stop.load() ? "stopped before a client connected" : error, false};
        if (end.code == km::kExitOk) say("%s", end.why);
    } else {
        say("client connected; streaming from %s", src.source_name());
        const OniVideoMode mode = src.depth_mode();
        std::string extra = "{\"helper\":\"kinect-mocap-helper\",\"helper_version\":\"" + std::string(kHelperVersion) +
                            "\",\"tracker\":" +
                            proto::detail::json_string(nite.library ? "NiTE " + nite.version_string() : "none") +
                            (nite.test_double_label.empty() ? ""
                                                            : ",\"tracker_test_double\":" +
                                                                  proto::detail::json_string(nite.test_double_label)) +
                            ",\"depth_width\":" + std::to_string(mode.resolutionX) +
                            ",\"depth_height\":" + std::to_string(mode.resolutionY) +
                            ",\"depth_hfov_rad\":" + json_number(src.hfov()) +
                            ",\"depth_vfov_rad\":" + json_number(src.vfov()) +
                            ",\"preview_every\":" + std::to_string(opt.preview_every) +
                            ",\"preview_width\":" + std::to_string(opt.preview_width) + "}";
        st.send(proto::encode_header(src.source_name(), src.mirrored(), mode.fps > 0 ? mode.fps : 30.0, utc_now(),
                                     extra));
        km::RawRecorder raw;
        if (!opt.record_oni.empty()) {
            std::string raw_error;
            bool started;
            {
                DriverCall in_driver;
                started = raw.start(src, opt.record_oni, raw_error);
            }
            if (!started) {
                end = {km::kExitRuntime, raw_error, true};
            } else {
                say("recording the raw %s to %s", raw.streams() > 1 ? "depth and colour" : "depth", raw.path());
            }
        }
        if (opt.record_oni.empty() || raw.active())
            end = nite.library ? run_tracking(src, nite, tracker, st) : run_preview_only(src, st);
        if (raw.active()) {
            g_closing_recorder.store(true);
            {
                DriverCall in_driver;   // the watchdog ends a recorder that hangs while closing its file
                raw.stop();
            }
            g_closing_recorder.store(false);
            say("raw recording written: %s", opt.record_oni);
        }
        if (end.send_end) st.send(proto::encode_end(st.skeleton_frames.load()));
        server.close_client();
        if (end.code == km::kExitOk)
            say("%s", end.why + ": " + std::to_string(st.depth_frames) + " depth frames, " +
                          std::to_string(st.skeleton_frames.load()) + " skeleton frames sent");
    }
    // Blender has everything by now; a driver that hangs while stopping costs only this process.
    // NiTE2's tracker is not shut down: that would destroy its streams, the step drivers crash in
    // (see OpenNISource::close); the process exit ends it.
    g_tearing_down_code.store(end.code);
    {
        DriverCall in_driver;
        src.close();
    }
    done.store(true);
    dog.join();
    if (end.code != km::kExitOk) fail(end.code, end.why);
    std::fflush(stdout);
    std::fflush(stderr);
    // _exit: OpenNI2's static teardown is as crash-prone as oniShutdown, and nothing is left to flush.
    _exit(end.code);
}
