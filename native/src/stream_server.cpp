#include "stream_server.h"

#include <arpa/inet.h>
#include <cerrno>
#include <cstring>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

namespace kinect_mocap {

StreamServer::~StreamServer() {
    close_client();
    if (listen_fd_ >= 0) ::close(listen_fd_);
}

bool StreamServer::listen_on(const std::string& host, int port, std::string& error) {
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
    addrinfo* found = nullptr;
    const std::string service = std::to_string(port);
    const int gai = ::getaddrinfo(host.c_str(), service.c_str(), &hints, &found);
    if (gai != 0) {
        error = "cannot resolve --host " + host + ": " + ::gai_strerror(gai);
        return false;
    }
    std::string last = "no address";
    for (addrinfo* a = found; a != nullptr; a = a->ai_next) {
        const int fd = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC, a->ai_protocol);
        if (fd < 0) {
            last = std::strerror(errno);
            continue;
        }
        // No SO_REUSEADDR on purpose: a second helper on the same port must fail loudly ("port in
        // use"), not share it. TIME_WAIT leftovers only affect a fixed port reused within a minute.
        if (::bind(fd, a->ai_addr, a->ai_addrlen) == 0 && ::listen(fd, 1) == 0) {
            sockaddr_storage bound{};
            socklen_t len = sizeof bound;
            ::getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &len);
            port_ = ntohs(bound.ss_family == AF_INET6 ? reinterpret_cast<sockaddr_in6*>(&bound)->sin6_port
                                                      : reinterpret_cast<sockaddr_in*>(&bound)->sin_port);
            listen_fd_ = fd;
            ::freeaddrinfo(found);
            return true;
        }
        last = std::strerror(errno);
        ::close(fd);
    }
    ::freeaddrinfo(found);
    error = "cannot listen on " + host + ":" + service + ": " + last;
    return false;
}

bool StreamServer::accept_client(const std::atomic<bool>& stop, std::string& error) {
    while (!stop.load()) {
        pollfd p{listen_fd_, POLLIN, 0};
        const int r = ::poll(&p, 1, 200);
        if (r < 0) {
            if (errno == EINTR) continue;
            error = std::string("poll on the listening socket failed: ") + std::strerror(errno);
            return false;
        }
        if (r == 0) continue;
        const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_CLOEXEC);
        if (fd < 0) {
            if (errno == EINTR || errno == ECONNABORTED || errno == EAGAIN) continue;
            error = std::string("accept failed: ") + std::strerror(errno);
            return false;
        }
        const int one = 1;
        ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        client_fd_ = fd;
        // One client per helper run: later connection attempts are refused, not queued forever.
        ::close(listen_fd_);
        listen_fd_ = -1;
        return true;
    }
    return false;
}

bool StreamServer::send_record(const std::vector<uint8_t>& record) {
    std::lock_guard<std::mutex> lock(send_mutex_);
    if (client_fd_ < 0 || gone_) return false;
    size_t off = 0;
    while (off < record.size()) {
        const ssize_t n = ::send(client_fd_, record.data() + off, record.size() - off, MSG_NOSIGNAL);
        if (n < 0) {
            if (errno == EINTR) continue;
            gone_ = true;
            return false;
        }
        off += static_cast<size_t>(n);
    }
    return true;
}

bool StreamServer::client_gone() {
    std::lock_guard<std::mutex> lock(send_mutex_);
    if (client_fd_ < 0 || gone_) return true;
    pollfd p{client_fd_, POLLIN | POLLRDHUP, 0};
    if (::poll(&p, 1, 0) <= 0) return false;
    if (p.revents & (POLLHUP | POLLERR | POLLRDHUP)) {
        gone_ = true;
        return true;
    }
    if (p.revents & POLLIN) {
        // The protocol is one-way; anything the client sends is discarded. recv() == 0 is its close.
        char sink[256];
        const ssize_t n = ::recv(client_fd_, sink, sizeof sink, MSG_DONTWAIT);
        if (n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR)) gone_ = true;
    }
    return gone_;
}

void StreamServer::close_client() {
    std::lock_guard<std::mutex> lock(send_mutex_);
    if (client_fd_ >= 0) {
        ::shutdown(client_fd_, SHUT_WR);  // FIN after the queued records; the client reads them all
        ::close(client_fd_);
        client_fd_ = -1;
    }
}

}  // namespace kinect_mocap
