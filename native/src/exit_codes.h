// The helper's exit codes: one per failure a user can act on (documented in native/README.md and
// mirrored by addon/kinect_mocap/capture/helper_process.py).
#ifndef KINECT_MOCAP_EXIT_CODES_H
#define KINECT_MOCAP_EXIT_CODES_H

namespace kinect_mocap {

enum ExitCode : int {
    kExitOk = 0,             // end of the recording, client disconnected, --max-frames reached, SIGTERM/SIGINT
    kExitUsage = 2,          // bad command line
    kExitNoDevice = 3,       // no OpenNI2 device / the --device URI did not open
    kExitNiteNotFound = 4,   // --nite library missing or not loadable (dlopen failed)
    kExitNiteAbi = 5,        // NiTE2 loaded but wrong version / struct layout / a required symbol missing
    kExitBadOni = 6,         // --oni file missing, not a recording OpenNI2 plays, or without a depth stream
    kExitPortInUse = 7,      // cannot listen on --host:--port
    kExitRuntime = 8,        // OpenNI2 or NiTE2 failed while running (init, stream start, tracker, stall)
};

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_EXIT_CODES_H
