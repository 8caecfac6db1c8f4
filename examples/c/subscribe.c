/* Reads frames of a camera from C: examples/c/subscribe.c
 *
 *   cc -std=c11 subscribe.c $(pkg-config --cflags --libs pinhole) -o subscribe
 *   (in a checkout: cargo build -p pinhole-capi, then
 *    cc -std=c11 -Iinclude examples/c/subscribe.c -Ltarget/debug -lpinhole -Wl,-rpath,$PWD/target/debug -o subscribe)
 *   ./subscribe cam0 10
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>

#include <pinhole.h>

int main(int argc, char **argv) {
    const char *camera = argc > 1 ? argv[1] : "cam0";
    long count = argc > 2 ? atol(argv[2]) : 10;

    pinhole_subscriber *sub = NULL;
    if (pinhole_subscriber_open_with(camera, PINHOLE_OPEN_RECONNECT, &sub) != PINHOLE_OK) {
        fprintf(stderr, "subscribe: %s\n", pinhole_last_error());
        return 1;
    }
    double K[9], D[PINHOLE_MAX_DISTORTION_COEFFS];
    uint32_t n_d = PINHOLE_MAX_DISTORTION_COEFFS;
    if (pinhole_camera_info(sub, K, D, &n_d) == PINHOLE_OK) {
        printf("fx %.1f fy %.1f cx %.1f cy %.1f, %u distortion coefficients\n", K[0], K[4], K[2], K[5], n_d);
    }
    for (long got = 0; got < count;) {
        pinhole_frame *frame = NULL;
        int rc = pinhole_subscriber_next(sub, 1000, &frame);
        if (rc == PINHOLE_TIMEOUT) {
            continue; /* no frame within a second */
        }
        if (rc == PINHOLE_ERR_DAEMON_GONE) {
            fprintf(stderr, "subscribe: %s (waiting for it)\n", pinhole_last_error());
            continue;
        }
        if (rc != PINHOLE_OK) {
            fprintf(stderr, "subscribe: %s: %s\n", pinhole_status_name(rc), pinhole_last_error());
            pinhole_subscriber_close(sub);
            return 1;
        }
        const uint8_t *rgb = pinhole_frame_data(frame); /* read-only, in shared memory */
        uint32_t w = pinhole_frame_width(frame), h = pinhole_frame_height(frame);
        const uint8_t *centre = rgb + (size_t)(h / 2) * pinhole_frame_stride(frame) + (size_t)(w / 2) * 3;
        printf("frame %" PRIu64 " %ux%u at %" PRIu64 " ns, centre RGB %u %u %u\n", pinhole_frame_sequence(frame), w,
               h, pinhole_frame_timestamp_ns(frame), centre[0], centre[1], centre[2]);
        pinhole_frame_release(frame);
        ++got;
    }
    pinhole_subscriber_close(sub);
    return 0;
}
