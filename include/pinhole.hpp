// pinhole.hpp: a header-only C++17 wrapper of pinhole.h (link with libpinhole, see
// `pkg-config --libs pinhole`).
//
//   pinhole::Subscriber sub("cam0", /*reconnect=*/true);
//   while (auto frame = sub.next(std::chrono::milliseconds(1000))) {   // nullopt: timeout
//       use(frame->data(), frame->width(), frame->height(), frame->stride());
//   }                                                                    // released here
//
// Errors are thrown as pinhole::Error (code() is a pinhole_status, what() the library's
// message). Subscriber and Frame are move-only RAII handles: a Subscriber closes itself, a
// Frame releases its sample (it may outlive its Subscriber, and may be destroyed on any
// thread). A Subscriber is used from one thread at a time. At most PINHOLE_MAX_HELD_FRAMES
// frames of one subscriber are alive at once; next() throws PINHOLE_ERR_FRAMES_HELD beyond.
#ifndef PINHOLE_HPP
#define PINHOLE_HPP

#include "pinhole.h"

#include <array>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace pinhole {

// A failed call: code() is the pinhole_status (< 0), what() its message.
class Error : public std::runtime_error {
public:
    Error(int code, const std::string &message) : std::runtime_error(message), code_(code) {}
    int code() const noexcept { return code_; }
    // "PINHOLE_ERR_NO_SUCH_CAMERA", ...
    const char *code_name() const noexcept { return pinhole_status_name(code_); }

private:
    int code_;
};

namespace detail {
// Throws for a negative status, returns the others (0, or 1 for "nothing there").
inline int check(int status) {
    if (status < 0) {
        throw Error(status, pinhole_last_error());
    }
    return status;
}

inline uint32_t millis(std::chrono::milliseconds timeout) {
    auto ms = timeout.count();
    if (ms < 0) {
        return 0;
    }
    return ms > static_cast<decltype(ms)>(UINT32_MAX) ? UINT32_MAX : static_cast<uint32_t>(ms);
}
}  // namespace detail

// The layout version of the library this program runs with (PINHOLE_LAYOUT_VERSION is the
// header's).
inline uint32_t layout_version() noexcept { return pinhole_layout_version(); }
inline std::string library_version() { return pinhole_library_version(); }

// A camera model (ROS sensor_msgs/CameraInfo terms, matrices row-major).
struct CameraModel {
    uint32_t width = 0;
    uint32_t height = 0;
    std::string distortion_model;
    std::vector<double> d;
    std::array<double, 9> k{};
    std::array<double, 9> r{};
    std::array<double, 12> p{};
    uint64_t calibration_id = 0;

    static CameraModel from_wire(const pinhole_camera_model &w) {
        CameraModel m;
        m.width = w.width;
        m.height = w.height;
        size_t model_len = w.model_len < PINHOLE_MAX_MODEL_NAME ? w.model_len : PINHOLE_MAX_MODEL_NAME;
        m.distortion_model.assign(reinterpret_cast<const char *>(w.model), model_len);
        size_t d_len = w.d_len < PINHOLE_MAX_DISTORTION_COEFFS ? w.d_len : PINHOLE_MAX_DISTORTION_COEFFS;
        m.d.assign(w.d, w.d + d_len);
        for (size_t i = 0; i < 9; ++i) {
            m.k[i] = w.k[i];
            m.r[i] = w.r[i];
        }
        for (size_t i = 0; i < 12; ++i) {
            m.p[i] = w.p[i];
        }
        m.calibration_id = w.calibration_id;
        return m;
    }
};

// One frame, read in place in the daemon's shared memory (read-only) until destroyed.
class Frame {
public:
    Frame(const Frame &) = delete;
    Frame &operator=(const Frame &) = delete;
    Frame(Frame &&other) noexcept : f_(std::exchange(other.f_, nullptr)) {}
    Frame &operator=(Frame &&other) noexcept {
        if (this != &other) {
            release();
            f_ = std::exchange(other.f_, nullptr);
        }
        return *this;
    }
    ~Frame() { release(); }

    // Gives the sample back now; the frame is empty afterwards (its accessors answer 0).
    void release() noexcept {
        pinhole_frame_release(f_);
        f_ = nullptr;
    }
    explicit operator bool() const noexcept { return f_ != nullptr; }

    const uint8_t *data() const noexcept { return pinhole_frame_data(f_); }
    size_t size() const noexcept { return pinhole_frame_size(f_); }
    uint32_t width() const noexcept { return pinhole_frame_width(f_); }
    uint32_t height() const noexcept { return pinhole_frame_height(f_); }
    uint32_t stride() const noexcept { return pinhole_frame_stride(f_); }
    uint32_t format() const noexcept { return pinhole_frame_format(f_); }
    uint64_t sequence() const noexcept { return pinhole_frame_sequence(f_); }
    // CLOCK_MONOTONIC at capture, ns.
    uint64_t timestamp_ns() const noexcept { return pinhole_frame_timestamp_ns(f_); }
    // Wall clock at capture, ns since the Unix epoch.
    uint64_t wall_time_ns() const noexcept { return pinhole_frame_wall_time_ns(f_); }
    uint64_t calibration_id() const noexcept { return pinhole_frame_calibration_id(f_); }
    uint64_t gap() const noexcept { return pinhole_frame_gap(f_); }
    bool first_after_reconnect() const noexcept { return pinhole_frame_first_after_reconnect(f_); }
    uint64_t latency_ns() const noexcept { return pinhole_frame_latency_ns(f_); }
    // The full header as published (nullptr for an empty frame).
    const pinhole_header *header() const noexcept { return pinhole_frame_header(f_); }
    // The C handle (still owned by this Frame).
    const pinhole_frame *get() const noexcept { return f_; }

private:
    friend class Subscriber;
    explicit Frame(pinhole_frame *f) noexcept : f_(f) {}
    pinhole_frame *f_ = nullptr;
};

// One camera's frames and camera model.
class Subscriber {
public:
    // Connects; throws Error (PINHOLE_ERR_NO_SUCH_CAMERA, _ACCESS_DENIED, ...). With
    // `reconnect`, next() throws PINHOLE_ERR_DAEMON_GONE once when the daemon goes away and
    // then waits for it to come back.
    explicit Subscriber(const std::string &camera, bool reconnect = false) {
        detail::check(pinhole_subscriber_open_with(camera.c_str(), reconnect ? PINHOLE_OPEN_RECONNECT : 0, &s_));
    }
    Subscriber(const Subscriber &) = delete;
    Subscriber &operator=(const Subscriber &) = delete;
    Subscriber(Subscriber &&other) noexcept : s_(std::exchange(other.s_, nullptr)) {}
    Subscriber &operator=(Subscriber &&other) noexcept {
        if (this != &other) {
            pinhole_subscriber_close(s_);
            s_ = std::exchange(other.s_, nullptr);
        }
        return *this;
    }
    ~Subscriber() { pinhole_subscriber_close(s_); }

    // The next frame within `timeout`, std::nullopt when none came.
    std::optional<Frame> next(std::chrono::milliseconds timeout) {
        pinhole_frame *f = nullptr;
        if (detail::check(pinhole_subscriber_next(s_, detail::millis(timeout), &f)) == PINHOLE_TIMEOUT) {
            return std::nullopt;
        }
        return Frame(f);
    }

    // A queued frame without waiting, std::nullopt when none is queued.
    std::optional<Frame> try_next() {
        pinhole_frame *f = nullptr;
        if (detail::check(pinhole_subscriber_try_next(s_, &f)) == PINHOLE_TIMEOUT) {
            return std::nullopt;
        }
        return Frame(f);
    }

    // The camera model, waiting up to `wait` for one; std::nullopt when none was published.
    std::optional<CameraModel> camera_model(std::chrono::milliseconds wait = std::chrono::milliseconds(0)) {
        pinhole_camera_model wire;
        if (detail::check(pinhole_subscriber_camera_model(s_, detail::millis(wait), &wire)) == PINHOLE_TIMEOUT) {
            return std::nullopt;
        }
        return CameraModel::from_wire(wire);
    }

    pinhole_stats stats() const {
        pinhole_stats st;
        detail::check(pinhole_subscriber_stats(s_, &st));
        return st;
    }

    // The C handle (still owned by this Subscriber).
    pinhole_subscriber *get() noexcept { return s_; }

private:
    pinhole_subscriber *s_ = nullptr;
};

// An encoded frame: a copy, valid until the next next() of its EncodedSubscriber.
struct EncodedFrame {
    const uint8_t *data;
    size_t size;
    const pinhole_header *header;
    uint64_t gap;
};

// A camera's JPEG or PNG stream (the daemon's `output.encode`).
class EncodedSubscriber {
public:
    explicit EncodedSubscriber(const std::string &camera, pinhole_codec codec = PINHOLE_CODEC_JPEG) {
        detail::check(pinhole_encoded_open(camera.c_str(), static_cast<uint32_t>(codec), &s_));
    }
    EncodedSubscriber(const EncodedSubscriber &) = delete;
    EncodedSubscriber &operator=(const EncodedSubscriber &) = delete;
    EncodedSubscriber(EncodedSubscriber &&other) noexcept : s_(std::exchange(other.s_, nullptr)) {}
    EncodedSubscriber &operator=(EncodedSubscriber &&other) noexcept {
        if (this != &other) {
            pinhole_encoded_close(s_);
            s_ = std::exchange(other.s_, nullptr);
        }
        return *this;
    }
    ~EncodedSubscriber() { pinhole_encoded_close(s_); }

    std::optional<EncodedFrame> next(std::chrono::milliseconds timeout) {
        pinhole_encoded_frame f;
        if (detail::check(pinhole_encoded_next(s_, detail::millis(timeout), &f)) == PINHOLE_TIMEOUT) {
            return std::nullopt;
        }
        return EncodedFrame{f.data, f.size, f.header, f.gap};
    }

private:
    pinhole_encoded_subscriber *s_ = nullptr;
};

// A camera seen on this machine.
struct CameraEntry {
    std::string camera;
    uint32_t layout_version;
    uint32_t publishers;
    uint32_t subscribers;
};

// The cameras published on this machine, sorted by name.
inline std::vector<CameraEntry> list_cameras() {
    std::vector<pinhole_camera_entry> raw;
    for (;;) {
        size_t n = raw.size();
        int status = pinhole_list_cameras(raw.empty() ? nullptr : raw.data(), &n);
        if (status == PINHOLE_ERR_BUFFER_TOO_SMALL) {
            raw.resize(n);  // a camera appeared between the calls: ask again
            continue;
        }
        detail::check(status);
        raw.resize(n);
        break;
    }
    std::vector<CameraEntry> out;
    out.reserve(raw.size());
    for (const auto &e : raw) {
        out.push_back(CameraEntry{e.camera, e.layout_version, e.publishers, e.subscribers});
    }
    return out;
}

// The camera's latest status from its daemon, std::nullopt when it publishes none.
inline std::optional<pinhole_camera_status> read_status(const std::string &camera) {
    pinhole_camera_status st;
    if (detail::check(pinhole_read_status(camera.c_str(), &st)) == PINHOLE_TIMEOUT) {
        return std::nullopt;
    }
    return st;
}

}  // namespace pinhole

#endif  // PINHOLE_HPP
