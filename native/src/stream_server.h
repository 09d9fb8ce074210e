// One-client TCP server for the capture stream: listen, wait for Blender to connect, send records,
// notice when the client goes away. Sends never raise SIGPIPE (MSG_NOSIGNAL).
#ifndef KINECT_MOCAP_STREAM_SERVER_H
#define KINECT_MOCAP_STREAM_SERVER_H

#include <atomic>
#include <cstdint>
#include <mutex>
#include <string>
#include <vector>

namespace kinect_mocap {

class StreamServer {
public:
    StreamServer() = default;
    ~StreamServer();
    StreamServer(const StreamServer&) = delete;
    StreamServer& operator=(const StreamServer&) = delete;

    // Bind and listen; port 0 picks a free port (see port()). False with `error` set on failure.
    bool listen_on(const std::string& host, int port, std::string& error);
    int port() const { return port_; }

    // Wait for the client; returns false if `stop` became true first (checked every 200 ms).
    bool accept_client(const std::atomic<bool>& stop, std::string& error);

    // Send a whole record; false once the client is gone (then every later send is false too).
    // Thread-safe: the watchdog may send the end record while the main thread is stuck in a driver.
    bool send_record(const std::vector<uint8_t>& record);

    // True when the client closed its end or reset the connection (non-blocking check).
    bool client_gone();

    void close_client();

private:
    int listen_fd_ = -1;
    int client_fd_ = -1;
    int port_ = 0;
    bool gone_ = false;
    std::mutex send_mutex_;
};

}  // namespace kinect_mocap

#endif  // KINECT_MOCAP_STREAM_SERVER_H
