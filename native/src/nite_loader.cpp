#include "nite_loader.h"

#include <dlfcn.h>
#include <link.h>
#include <sys/stat.h>

#include <climits>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "exit_codes.h"

namespace kinect_mocap {

std::string NiteApi::version_string() const {
    return std::to_string(version.major) + "." + std::to_string(version.minor) + "." +
           std::to_string(version.maintenance) + "." + std::to_string(version.build);
}

namespace {

template <typename Fn>
bool resolve(void* lib, const char* name, Fn& out, std::string& missing) {
    dlerror();
    void* sym = dlsym(lib, name);
    if (sym == nullptr) {
        if (!missing.empty()) missing += ", ";
        missing += name;
        return false;
    }
    out = reinterpret_cast<Fn>(sym);
    return true;
}

int count_openni2(dl_phdr_info* info, size_t, void* data) {
    const char* name = info->dlpi_name;
    if (name != nullptr && std::strstr(name, "libOpenNI2.so") != nullptr)
        static_cast<std::vector<std::string>*>(data)->push_back(name);
    return 0;
}

}  // namespace

int load_nite(const std::string& path, NiteApi& api, std::string& error) {
    api = NiteApi{};
    api.path = path;
    struct stat st{};
    if (::stat(path.c_str(), &st) != 0) {
        error = "NiTE2 not found: no file at " + path +
                " (set the path to libNiTE2.so from your NiTE 2.2 installation, e.g. NiTE-Linux-x64-2.2/Redist/libNiTE2.so)";
        return kExitNiteNotFound;
    }
    if (S_ISDIR(st.st_mode)) {
        error = "NiTE2 not found: " + path + " is a directory; give the path of libNiTE2.so itself";
        return kExitNiteNotFound;
    }
    // An absolute path: dlopen() searches the library path, not the working directory, for a bare name.
    char real[PATH_MAX];
    const std::string file = ::realpath(path.c_str(), real) ? std::string(real) : path;
    void* lib = dlopen(file.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (lib == nullptr) {
        const char* why = dlerror();
        const std::string reason = why ? why : "dlopen failed";
        // A file that is not a shared library for this machine (a 32-bit or Windows NiTE2, a text file)
        // is the wrong ABI; anything else (a dependency such as libOpenNI2.so missing) is "cannot load".
        const bool not_for_us = reason.find("ELF") != std::string::npos || reason.find("file too short") != std::string::npos;
        error = (not_for_us ? "NiTE2 ABI mismatch: " + path + " is not a shared library for this machine: "
                            : "NiTE2 could not be loaded from " + path + ": ") + reason;
        if (reason.find("libOpenNI2") != std::string::npos)
            error += " (NiTE2 links against the name libOpenNI2.so: install libopenni2-dev, which provides it)";
        return not_for_us ? kExitNiteAbi : kExitNiteNotFound;
    }
    api.library = lib;

    // NiTE2 must share the helper's OpenNI2: a second copy (one shipped beside NiTE2 and found
    // through its RPATH) has its own device table, and the device NiTE2 is given means nothing there.
    std::vector<std::string> openni;
    dl_iterate_phdr(count_openni2, &openni);
    if (openni.size() > 1) {
        api.warning = "NiTE2 loaded a second OpenNI2 library:";
        for (const std::string& o : openni) api.warning += " " + o;
        api.warning += " -- remove the copy beside NiTE2 so that it uses the system's";
    }

    std::string missing;
    nite2::niteGetVersion_fn get_version = nullptr;
    resolve(lib, "niteGetVersion", get_version, missing);
    resolve(lib, "niteInitialize", api.initialize, missing);
    resolve(lib, "niteShutdown", api.shutdown, missing);
    resolve(lib, "niteInitializeUserTrackerByDevice", api.init_user_tracker_by_device, missing);
    resolve(lib, "niteReadUserTrackerFrame", api.read_user_tracker_frame, missing);
    resolve(lib, "niteUserTrackerFrameRelease", api.user_tracker_frame_release, missing);
    resolve(lib, "niteStartSkeletonTracking", api.start_skeleton_tracking, missing);
    resolve(lib, "niteSetSkeletonSmoothing", api.set_skeleton_smoothing, missing);
    if (!missing.empty()) {
        error = "NiTE2 ABI mismatch: " + path + " does not export " + missing + " (is it NiTE 2.x's libNiTE2.so?)";
        unload_nite(api);
        return kExitNiteAbi;
    }
    std::string optional;
    resolve(lib, "niteShutdownUserTracker", api.shutdown_user_tracker, optional);

    // The project's test double announces itself, so no log or take can pass it off as real tracking.
    typedef const char* (*label_fn)();
    label_fn label = nullptr;
    if (resolve(lib, "kinect_mocap_nite2_test_double", label, optional) && label != nullptr) {
        const char* text = label();
        api.test_double_label = text ? text : "test double";
    }

    api.version = get_version();
    if (api.version.major == 2 && api.version.minor == 2) {
        api.user_stride = nite2::kUserDataSize22;
    } else if (api.version.major == 2 && api.version.minor == 3) {
        api.user_stride = nite2::kUserDataSize23;
    } else {
        error = "NiTE2 ABI mismatch: " + path + " is NiTE " + api.version_string() +
                "; this helper knows the struct layouts of NiTE 2.2 (NiteSkeleton 604 bytes) and 2.3 (608 bytes) only";
        unload_nite(api);
        return kExitNiteAbi;
    }
    return kExitOk;
}

void unload_nite(NiteApi& api) {
    if (api.library != nullptr) dlclose(api.library);
    api.library = nullptr;
}

}  // namespace kinect_mocap
