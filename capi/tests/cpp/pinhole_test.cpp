// The C++ test program of include/pinhole.hpp, run by capi/tests/c_programs.rs and
// tools/access/test.sh. Modes (as the C program's):
//   dump CAMERA COUNT DIR   COUNT frames as DIR/<sequence>.rgb and DIR/camera_info.txt
//   reconnect CAMERA COUNT  READY, GONE, BACK <seq>, then COUNT frames of the restarted daemon
//   timeout CAMERA          a stopped daemon: next() is std::nullopt
//   held CAMERA             the third held Frame throws PINHOLE_ERR_FRAMES_HELD; moves; a Frame
//                           outlives its Subscriber
//   errors CAMERA           pinhole::Error codes and messages, list_cameras, read_status
//   denied CAMERA           expects PINHOLE_ERR_ACCESS_DENIED naming the group
// Prints "FAIL ..." and exits 1 on the first failed check.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>
#include <sys/stat.h>
#include <thread>
#include <utility>

#include "pinhole.hpp"

using namespace std::chrono_literals;

#define CHECK(cond, what)                                                                      \
    do {                                                                                       \
        if (!(cond)) {                                                                         \
            std::cout << "FAIL " << __FILE__ << ":" << __LINE__ << ": " #cond ": " << what << std::endl; \
            std::exit(1);                                                                      \
        }                                                                                      \
    } while (0)

static void write_list(std::ofstream &out, const char *key, const double *v, size_t n) {
    out << key;
    char buf[64];
    for (size_t i = 0; i < n; ++i) {
        std::snprintf(buf, sizeof buf, " %.17g", v[i]);
        out << buf;
    }
    out << "\n";
}

static int dump(const std::string &camera, long count, const std::string &dir) {
    mkdir(dir.c_str(), 0755);
    pinhole::Subscriber sub(camera, true);
    auto model = sub.camera_model(5000ms);
    CHECK(model.has_value(), "no camera model");
    {
        std::ofstream out(dir + "/camera_info.txt");
        out << "width " << model->width << "\nheight " << model->height << "\ndistortion_model "
            << model->distortion_model << "\ncalibration_id " << model->calibration_id << "\n";
        write_list(out, "K", model->k.data(), 9);
        write_list(out, "D", model->d.data(), model->d.size());
        write_list(out, "R", model->r.data(), 9);
        write_list(out, "P", model->p.data(), 12);
    }
    for (long got = 0; got < count;) {
        std::optional<pinhole::Frame> frame;
        try {
            frame = sub.next(10s);
        } catch (const pinhole::Error &e) {
            CHECK(e.code() == PINHOLE_ERR_DAEMON_GONE, e.what());
            continue;
        }
        CHECK(frame.has_value(), "no frame within 10 s after " << got);
        CHECK(frame->size() == size_t(frame->stride()) * frame->height(), "size");
        CHECK(frame->header()->sequence == frame->sequence(), "header");
        std::ofstream out(dir + "/" + std::to_string(frame->sequence()) + ".rgb", std::ios::binary);
        out.write(reinterpret_cast<const char *>(frame->data()), std::streamsize(frame->size()));
        out.close();
        std::cout << "FRAME " << frame->sequence() << " " << frame->timestamp_ns() << std::endl;
        ++got;
    }
    return 0;
}

static int reconnect(const std::string &camera, long count) {
    pinhole::Subscriber sub(camera, true);
    bool gone = false, back = false, ready = false;
    long after = 0;
    for (int i = 0; i < 1200 && after < count; ++i) {
        std::optional<pinhole::Frame> frame;
        try {
            frame = sub.next(1000ms);
        } catch (const pinhole::Error &e) {
            CHECK(e.code() == PINHOLE_ERR_DAEMON_GONE, e.code_name() << ": " << e.what());
            if (!gone) {
                std::cout << "GONE " << e.what() << std::endl;
            }
            gone = true;
            continue;
        }
        if (!frame) {
            continue;
        }
        if (!ready) {
            std::cout << "READY " << frame->sequence() << std::endl;
            ready = true;
        }
        if (frame->first_after_reconnect()) {
            CHECK(gone, "first_after_reconnect before DAEMON_GONE");
            std::cout << "BACK " << frame->sequence() << std::endl;
            back = true;
        }
        if (back) {
            ++after;
        }
    }
    CHECK(gone && back && after == count, "gone " << gone << " back " << back << " after " << after);
    std::cout << "RECONNECTED " << sub.stats().reconnects << std::endl;
    return 0;
}

static int timeout(const std::string &camera) {
    pinhole::Subscriber sub(camera);
    while (sub.try_next()) {
    }
    auto frame = sub.next(300ms);
    CHECK(!frame.has_value(), "a frame from a stopped daemon");
    std::cout << "TIMEOUT ok" << std::endl;
    return 0;
}

static int held(const std::string &camera) {
    std::optional<pinhole::Frame> kept;
    {
        pinhole::Subscriber sub(camera);
        auto a = sub.next(10s);
        auto b = sub.next(10s);
        CHECK(a && b, "two frames");
        try {
            auto c = sub.next(10s);
            CHECK(false, "a third frame while two are held");
        } catch (const pinhole::Error &e) {
            CHECK(e.code() == PINHOLE_ERR_FRAMES_HELD, e.code_name());
            CHECK(std::strcmp(e.code_name(), "PINHOLE_ERR_FRAMES_HELD") == 0, e.code_name());
            CHECK(std::string(e.what()).find("still held") != std::string::npos, e.what());
            std::cout << "HELD " << e.what() << std::endl;
        }
        // Moving a frame keeps one sample; releasing it (on another thread) frees the slot.
        pinhole::Frame moved = std::move(*a);
        CHECK(!*a && moved, "moved-from is empty");
        CHECK(a->width() == 0, "an empty frame answers 0");
        std::thread([f = std::move(moved)]() mutable { f.release(); }).join();
        auto c = sub.next(10s);
        CHECK(c && c->sequence() > b->sequence(), "a frame after the release");
        CHECK(sub.stats().held == 2, "held " << sub.stats().held);
        kept = std::move(b);
    }
    // The subscriber is gone; its frame is still readable.
    CHECK(kept && kept->data() != nullptr && kept->size() == size_t(kept->stride()) * kept->height(), "kept frame");
    unsigned long sum = 0;
    for (size_t i = 0; i < kept->size(); ++i) {
        sum += kept->data()[i];
    }
    std::cout << "HELD ok " << (sum & 1) << std::endl;
    return 0;
}

static int errors(const std::string &camera) {
    try {
        pinhole::Subscriber sub("nope");
        CHECK(false, "opened a camera nobody publishes");
    } catch (const pinhole::Error &e) {
        CHECK(e.code() == PINHOLE_ERR_NO_SUCH_CAMERA, e.code_name());
        CHECK(std::string(e.what()).find("no camera `nope`") != std::string::npos, e.what());
        std::cout << "NO_SUCH_CAMERA " << e.what() << std::endl;
    }
    try {
        pinhole::Subscriber sub("a/b");
        CHECK(false, "a bad name");
    } catch (const pinhole::Error &e) {
        CHECK(e.code() == PINHOLE_ERR_INVALID_ARGUMENT, e.code_name());
    }
    bool found = false;
    for (const auto &c : pinhole::list_cameras()) {
        found |= c.camera == camera && c.publishers >= 1 && c.layout_version == PINHOLE_LAYOUT_VERSION;
    }
    CHECK(found, camera << " listed");
    auto st = pinhole::read_status(camera);
    CHECK(st && std::strlen(st->state) > 0, "status");
    CHECK(pinhole::layout_version() == PINHOLE_LAYOUT_VERSION, "layout version");
    // Subscribers move.
    pinhole::Subscriber a(camera);
    pinhole::Subscriber b = std::move(a);
    CHECK(b.next(10s).has_value(), "a frame through the moved subscriber");
    std::cout << "ERRORS ok " << pinhole::library_version() << std::endl;
    return 0;
}

static int denied(const std::string &camera) {
    try {
        pinhole::Subscriber sub(camera);
    } catch (const pinhole::Error &e) {
        std::cout << "DENIED " << e.code_name() << ": " << e.what() << std::endl;
        CHECK(e.code() == PINHOLE_ERR_ACCESS_DENIED, e.code_name());
        CHECK(std::string(e.what()).find("group `") != std::string::npos, e.what());
        return 0;
    }
    CHECK(false, "opened " << camera);
    return 1;
}

int main(int argc, char **argv) {
    std::string mode = argc > 1 ? argv[1] : "";
    try {
        if (argc >= 5 && mode == "dump") return dump(argv[2], std::atol(argv[3]), argv[4]);
        if (argc >= 4 && mode == "reconnect") return reconnect(argv[2], std::atol(argv[3]));
        if (argc >= 3 && mode == "timeout") return timeout(argv[2]);
        if (argc >= 3 && mode == "held") return held(argv[2]);
        if (argc >= 3 && mode == "errors") return errors(argv[2]);
        if (argc >= 3 && mode == "denied") return denied(argv[2]);
    } catch (const pinhole::Error &e) {
        std::cout << "FAIL " << e.code_name() << ": " << e.what() << std::endl;
        return 1;
    }
    std::cerr << "usage: pinhole_test_cpp dump|reconnect|timeout|held|errors|denied CAMERA [ARGS]\n";
    return 2;
}
