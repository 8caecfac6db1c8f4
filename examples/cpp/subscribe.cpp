// Reads frames of a camera from C++17: examples/cpp/subscribe.cpp
//
//   c++ -std=c++17 subscribe.cpp $(pkg-config --cflags --libs pinhole) -o subscribe
//   (in a checkout: cargo build -p pinhole-capi, then
//    c++ -std=c++17 -Iinclude examples/cpp/subscribe.cpp -Ltarget/debug -lpinhole -Wl,-rpath,$PWD/target/debug -o subscribe)
//   ./subscribe cam0 10
#include <chrono>
#include <cstdlib>
#include <iostream>

#include <pinhole.hpp>

int main(int argc, char **argv) {
    const char *camera = argc > 1 ? argv[1] : "cam0";
    long count = argc > 2 ? std::atol(argv[2]) : 10;
    try {
        pinhole::Subscriber sub(camera, /*reconnect=*/true);
        if (auto model = sub.camera_model()) {
            std::cout << model->distortion_model << " model, fx " << model->k[0] << ", calibration "
                      << model->calibration_id << "\n";
        }
        for (long got = 0; got < count;) {
            try {
                auto frame = sub.next(std::chrono::seconds(1));
                if (!frame) {
                    continue;  // no frame within a second
                }
                std::cout << "frame " << frame->sequence() << " " << frame->width() << "x" << frame->height()
                          << ", gap " << frame->gap() << "\n";
                ++got;
            } catch (const pinhole::Error &e) {
                if (e.code() != PINHOLE_ERR_DAEMON_GONE) {
                    throw;
                }
                std::cerr << "subscribe: " << e.what() << " (waiting for it)\n";
            }
        }
    } catch (const pinhole::Error &e) {
        std::cerr << "subscribe: " << e.code_name() << ": " << e.what() << "\n";
        return 1;
    }
    return 0;
}
