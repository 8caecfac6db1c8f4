/* The C test program of libpinhole, run by capi/tests/c_programs.rs against its own daemon and
 * by tools/access/test.sh as other users against the packaged layout. One mode per run:
 *
 *   dump CAMERA COUNT DIR   COUNT frames as DIR/<sequence>.rgb and DIR/camera_info.txt, like
 *                           examples/dump_frames (prints FRAME <seq> <capture_monotonic_ns>)
 *   reconnect CAMERA COUNT  reads through a daemon restart: READY, GONE, BACK <seq>, then COUNT
 *                           frames of the new daemon
 *   timeout CAMERA          a stopped (SIGSTOP) daemon: next() answers PINHOLE_TIMEOUT
 *   held CAMERA             a third held frame is refused with PINHOLE_ERR_FRAMES_HELD; a frame
 *                           released on another thread frees its slot; a frame outlives its
 *                           subscriber
 *   errors CAMERA           error codes and messages, list_cameras, status, versions
 *   jpeg CAMERA             one frame of the JPEG stream
 *   denied CAMERA           expects PINHOLE_ERR_ACCESS_DENIED naming the group to join
 *   bench CAMERA COUNT      per-frame cost of next + reading every pixel (microseconds)
 *
 * Prints "FAIL ..." and exits 1 on the first failed check, exits 0 when all passed. */
#define _POSIX_C_SOURCE 200809L
#include <errno.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>

#include "pinhole.h"

#define CHECK(cond, ...)                                              \
    do {                                                              \
        if (!(cond)) {                                                \
            printf("FAIL %s:%d: %s: ", __FILE__, __LINE__, #cond);    \
            printf(__VA_ARGS__);                                      \
            printf(" (last error: %s)\n", pinhole_last_error());      \
            exit(1);                                                  \
        }                                                             \
    } while (0)

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static void write_list(FILE *f, const char *key, const double *v, size_t n) {
    fprintf(f, "%s", key);
    for (size_t i = 0; i < n; ++i) {
        fprintf(f, " %.17g", v[i]);
    }
    fprintf(f, "\n");
}

/* The camera model as examples/dump_frames writes it (numbers with 17 digits: the test
 * compares them as doubles), after checking that pinhole_camera_info agrees with it. */
static void write_camera_info(pinhole_subscriber *s, const char *dir) {
    pinhole_camera_model m;
    int rc = pinhole_subscriber_camera_model(s, 5000, &m);
    CHECK(rc == PINHOLE_OK, "camera model: %s", pinhole_status_name(rc));
    CHECK(m.layout_version == PINHOLE_LAYOUT_VERSION, "model version %u", m.layout_version);
    CHECK(m.d_len <= PINHOLE_MAX_DISTORTION_COEFFS && m.model_len <= PINHOLE_MAX_MODEL_NAME, "lengths");

    double K[9], D[PINHOLE_MAX_DISTORTION_COEFFS];
    uint32_t n_d = 0;
    rc = pinhole_camera_info(s, K, NULL, &n_d);
    if (m.d_len > 0) {
        CHECK(rc == PINHOLE_ERR_BUFFER_TOO_SMALL, "no room for D: %s", pinhole_status_name(rc));
        CHECK(n_d == m.d_len, "*n_d %u is the count needed %u", n_d, m.d_len);
        CHECK(strstr(pinhole_last_error(), "room for 0") != NULL, "message");
    }
    n_d = PINHOLE_MAX_DISTORTION_COEFFS;
    rc = pinhole_camera_info(s, K, D, &n_d);
    CHECK(rc == PINHOLE_OK, "camera_info: %s", pinhole_status_name(rc));
    CHECK(n_d == m.d_len, "n_d %u, model %u", n_d, m.d_len);
    CHECK(memcmp(K, m.k, sizeof K) == 0, "K differs from the model's");
    CHECK(memcmp(D, m.d, n_d * sizeof(double)) == 0, "D differs from the model's");

    char path[4096];
    snprintf(path, sizeof path, "%s/camera_info.txt", dir);
    FILE *f = fopen(path, "w");
    CHECK(f != NULL, "open %s: %s", path, strerror(errno));
    fprintf(f, "width %u\nheight %u\ndistortion_model %.*s\ncalibration_id %llu\n", m.width, m.height,
            (int)m.model_len, (const char *)m.model, (unsigned long long)m.calibration_id);
    write_list(f, "K", m.k, 9);
    write_list(f, "D", m.d, m.d_len);
    write_list(f, "R", m.r, 9);
    write_list(f, "P", m.p, 12);
    fclose(f);
}

/* The accessors agree with the header, and the header describes the pixels. */
static void check_frame(const pinhole_frame *f) {
    const pinhole_header *h = pinhole_frame_header(f);
    CHECK(h != NULL, "header");
    CHECK(h->layout_version == PINHOLE_LAYOUT_VERSION, "version %u", h->layout_version);
    CHECK(h->format == PINHOLE_FORMAT_RGB8 && pinhole_frame_format(f) == PINHOLE_FORMAT_RGB8, "format");
    CHECK(pinhole_frame_width(f) == h->width && pinhole_frame_height(f) == h->height, "size");
    CHECK(pinhole_frame_stride(f) == h->width * 3, "stride %u", pinhole_frame_stride(f));
    CHECK(pinhole_frame_size(f) == (size_t)h->stride * h->height, "bytes");
    CHECK(pinhole_frame_sequence(f) == h->sequence, "sequence");
    CHECK(pinhole_frame_timestamp_ns(f) == h->capture_monotonic_ns, "timestamp");
    CHECK(pinhole_frame_wall_time_ns(f) == h->capture_wall_ns, "wall time");
    CHECK(pinhole_frame_calibration_id(f) == h->calibration_id, "calibration id");
    CHECK(pinhole_frame_received_ns(f) >= h->capture_monotonic_ns, "received before capture");
    CHECK(pinhole_frame_data(f) != NULL, "data");
}

/* The mapping of this process that holds `p` (from /proc/self/maps): its permissions and file.
 * 0 when found. */
static int mapping_of(const void *p, char perms[8], char path[4096]) {
    FILE *maps = fopen("/proc/self/maps", "r");
    if (maps == NULL) {
        return -1;
    }
    char line[4352];
    int found = -1;
    while (found != 0 && fgets(line, sizeof line, maps) != NULL) {
        unsigned long start, end;
        char file[4096] = "";
        if (sscanf(line, "%lx-%lx %7s %*s %*s %*s %4095s", &start, &end, perms, file) >= 3 &&
            (uintptr_t)p >= start && (uintptr_t)p < end) {
            snprintf(path, 4096, "%s", file);
            found = 0;
        }
    }
    fclose(maps);
    return found;
}

static int dump(const char *camera, long count, const char *dir) {
    mkdir(dir, 0755);
    pinhole_subscriber *s = NULL;
    int rc = pinhole_subscriber_open_with(camera, PINHOLE_OPEN_RECONNECT, &s);
    CHECK(rc == PINHOLE_OK && s != NULL, "open %s: %s", camera, pinhole_status_name(rc));
    write_camera_info(s, dir);
    for (long got = 0; got < count;) {
        pinhole_frame *f = NULL;
        rc = pinhole_subscriber_next(s, 10000, &f);
        if (rc == PINHOLE_ERR_DAEMON_GONE) {
            continue;
        }
        CHECK(rc == PINHOLE_OK, "next after %ld frames: %s", got, pinhole_status_name(rc));
        check_frame(f);
        char path[4096];
        snprintf(path, sizeof path, "%s/%llu.rgb", dir, (unsigned long long)pinhole_frame_sequence(f));
        FILE *out = fopen(path, "wb");
        CHECK(out != NULL, "open %s", path);
        CHECK(fwrite(pinhole_frame_data(f), 1, pinhole_frame_size(f), out) == pinhole_frame_size(f), "write");
        fclose(out);
        if (got == 0) {
            /* Zero-copy: the pixels are in a mapping of the daemon's shared-memory file. */
            char perms[8] = "", file[4096] = "";
            CHECK(mapping_of(pinhole_frame_data(f), perms, file) == 0, "no mapping holds the pixels");
            printf("SHM %s %s\n", perms, file);
        }
        printf("FRAME %llu %llu\n", (unsigned long long)pinhole_frame_sequence(f),
               (unsigned long long)pinhole_frame_timestamp_ns(f));
        fflush(stdout);
        pinhole_frame_release(f);
        ++got;
    }
    pinhole_subscriber_close(s);
    return 0;
}

static int reconnect(const char *camera, long count) {
    pinhole_subscriber *s = NULL;
    int rc = pinhole_subscriber_open_with(camera, PINHOLE_OPEN_RECONNECT, &s);
    CHECK(rc == PINHOLE_OK, "open: %s", pinhole_status_name(rc));
    int gone = 0, back = 0, ready = 0;
    long after = 0;
    /* A bound on the loop, not a timing check: 1200 waits of at most 1 s each. */
    for (int i = 0; i < 1200 && after < count; ++i) {
        pinhole_frame *f = NULL;
        rc = pinhole_subscriber_next(s, 1000, &f);
        if (rc == PINHOLE_ERR_DAEMON_GONE) {
            CHECK(strstr(pinhole_last_error(), "daemon is gone") != NULL, "gone message");
            if (!gone) {
                printf("GONE %s\n", pinhole_last_error());
                fflush(stdout);
            }
            gone = 1;
            continue;
        }
        if (rc == PINHOLE_TIMEOUT) {
            CHECK(f == NULL, "no frame on a timeout");
            continue;
        }
        CHECK(rc == PINHOLE_OK, "next: %s", pinhole_status_name(rc));
        check_frame(f);
        if (!ready) {
            printf("READY %llu\n", (unsigned long long)pinhole_frame_sequence(f));
            fflush(stdout);
            ready = 1;
        }
        if (pinhole_frame_first_after_reconnect(f)) {
            CHECK(gone, "first_after_reconnect without DAEMON_GONE before");
            printf("BACK %llu\n", (unsigned long long)pinhole_frame_sequence(f));
            fflush(stdout);
            back = 1;
        }
        if (back) {
            ++after;
        }
        pinhole_frame_release(f);
    }
    CHECK(gone && back && after == count, "gone %d back %d, %ld frames after", gone, back, after);
    pinhole_stats st;
    CHECK(pinhole_subscriber_stats(s, &st) == PINHOLE_OK, "stats");
    CHECK(st.reconnects >= 1 && st.connected == 1 && st.held == 0, "stats %llu %u %u",
          (unsigned long long)st.reconnects, st.connected, st.held);
    pinhole_subscriber_close(s);
    printf("RECONNECTED %llu\n", (unsigned long long)st.reconnects);
    return 0;
}

static int timeout(const char *camera) {
    pinhole_subscriber *s = NULL;
    int rc = pinhole_subscriber_open(camera, &s);
    CHECK(rc == PINHOLE_OK, "open: %s", pinhole_status_name(rc));
    pinhole_frame *f = NULL;
    /* Whatever was queued before the daemon stopped. */
    while ((rc = pinhole_subscriber_try_next(s, &f)) == PINHOLE_OK) {
        pinhole_frame_release(f);
    }
    CHECK(rc == PINHOLE_TIMEOUT && f == NULL, "try_next: %s", pinhole_status_name(rc));
    f = (pinhole_frame *)1;
    rc = pinhole_subscriber_next(s, 300, &f);
    CHECK(rc == PINHOLE_TIMEOUT, "next on a stopped daemon: %s", pinhole_status_name(rc));
    CHECK(f == NULL, "*out is NULL on a timeout");
    CHECK(strcmp(pinhole_last_error(), "") == 0, "no message after a timeout");
    pinhole_subscriber_close(s);
    printf("TIMEOUT ok\n");
    return 0;
}

static void *release_on_thread(void *frame) {
    pinhole_frame_release((pinhole_frame *)frame);
    return NULL;
}

static uint64_t checksum(const pinhole_frame *f) {
    const uint8_t *p = pinhole_frame_data(f);
    uint64_t sum = 0;
    for (size_t i = 0, n = pinhole_frame_size(f); i < n; ++i) {
        sum += p[i];
    }
    return sum;
}

static int held(const char *camera) {
    pinhole_subscriber *s = NULL;
    int rc = pinhole_subscriber_open(camera, &s);
    CHECK(rc == PINHOLE_OK, "open: %s", pinhole_status_name(rc));
    pinhole_frame *a = NULL, *b = NULL, *c = NULL;
    CHECK(pinhole_subscriber_next(s, 10000, &a) == PINHOLE_OK, "first");
    CHECK(pinhole_subscriber_next(s, 10000, &b) == PINHOLE_OK, "second");
    rc = pinhole_subscriber_next(s, 10000, &c);
    CHECK(rc == PINHOLE_ERR_FRAMES_HELD, "third: %s", pinhole_status_name(rc));
    CHECK(c == NULL, "no frame");
    CHECK(strstr(pinhole_last_error(), "2 frames are still held") != NULL, "message");
    printf("HELD %s\n", pinhole_last_error());
    rc = pinhole_subscriber_try_next(s, &c);
    CHECK(rc == PINHOLE_ERR_FRAMES_HELD, "try_next too: %s", pinhole_status_name(rc));

    pthread_t t;
    CHECK(pthread_create(&t, NULL, release_on_thread, a) == 0, "thread");
    pthread_join(t, NULL);
    rc = pinhole_subscriber_next(s, 10000, &c);
    CHECK(rc == PINHOLE_OK, "after a release on another thread: %s", pinhole_status_name(rc));
    CHECK(pinhole_frame_sequence(c) > pinhole_frame_sequence(b), "in order");

    uint64_t before = checksum(b);
    pinhole_subscriber_close(s);
    CHECK(checksum(b) == before, "a frame outlives its subscriber");
    check_frame(b);
    pinhole_frame_release(b);
    pinhole_frame_release(c);
    printf("HELD ok\n");
    return 0;
}

static int errors(const char *camera) {
    pinhole_subscriber *s = (pinhole_subscriber *)1;
    int rc = pinhole_subscriber_open("nope", &s);
    CHECK(rc == PINHOLE_ERR_NO_SUCH_CAMERA, "%s", pinhole_status_name(rc));
    CHECK(s == NULL, "*out NULL after a failure");
    CHECK(strstr(pinhole_last_error(), "no camera `nope`") != NULL, "message");
    CHECK(strstr(pinhole_last_error(), camera) != NULL, "the message lists the published cameras");
    printf("NO_SUCH_CAMERA %s\n", pinhole_last_error());
    rc = pinhole_subscriber_open(NULL, &s);
    CHECK(rc == PINHOLE_ERR_INVALID_ARGUMENT && strcmp(pinhole_last_error(), "camera is NULL") == 0, "NULL");
    rc = pinhole_subscriber_open("a/b", &s);
    CHECK(rc == PINHOLE_ERR_INVALID_ARGUMENT && strstr(pinhole_last_error(), "camera name") != NULL, "name");
    CHECK(pinhole_subscriber_next(NULL, 0, NULL) == PINHOLE_ERR_INVALID_ARGUMENT, "NULLs");
    CHECK(pinhole_frame_data(NULL) == NULL && pinhole_frame_width(NULL) == 0, "NULL frame");
    CHECK(strcmp(pinhole_status_name(PINHOLE_ERR_FRAMES_HELD), "PINHOLE_ERR_FRAMES_HELD") == 0, "names");
    CHECK(pinhole_layout_version() == PINHOLE_LAYOUT_VERSION, "layout version");
    CHECK(strlen(pinhole_library_version()) > 0, "library version");

    size_t n = 0;
    rc = pinhole_list_cameras(NULL, &n);
    CHECK(rc == PINHOLE_ERR_BUFFER_TOO_SMALL && n >= 1, "list with no room: %s, n %zu", pinhole_status_name(rc), n);
    pinhole_camera_entry entries[16];
    n = 16;
    CHECK(pinhole_list_cameras(entries, &n) == PINHOLE_OK, "list");
    int found = 0;
    for (size_t i = 0; i < n; ++i) {
        if (strcmp(entries[i].camera, camera) == 0) {
            found = 1;
            CHECK(entries[i].layout_version == PINHOLE_LAYOUT_VERSION && entries[i].publishers >= 1, "entry");
        }
    }
    CHECK(found, "%s is listed", camera);

    pinhole_camera_status st;
    rc = pinhole_read_status(camera, &st);
    CHECK(rc == PINHOLE_OK, "status: %s", pinhole_status_name(rc));
    CHECK(strlen(st.state) > 0, "state");
    printf("STATUS %s %.1f fps, %llu published\n", st.state, st.fps, (unsigned long long)st.frames_published);
    printf("ERRORS ok\n");
    return 0;
}

static int jpeg(const char *camera) {
    pinhole_encoded_subscriber *s = NULL;
    int rc = pinhole_encoded_open(camera, PINHOLE_CODEC_JPEG, &s);
    CHECK(rc == PINHOLE_OK, "open: %s", pinhole_status_name(rc));
    pinhole_encoded_frame f;
    rc = PINHOLE_TIMEOUT;
    for (int i = 0; i < 60 && rc == PINHOLE_TIMEOUT; ++i) {
        rc = pinhole_encoded_next(s, 1000, &f);
    }
    CHECK(rc == PINHOLE_OK, "next: %s", pinhole_status_name(rc));
    CHECK(f.size > 4 && f.data[0] == 0xFF && f.data[1] == 0xD8 && f.data[2] == 0xFF, "a JPEG");
    CHECK(f.header->format == PINHOLE_FORMAT_JPEG && f.header->stride == 0 && f.header->width > 0, "header");
    printf("JPEG %zu bytes %ux%u seq %llu\n", f.size, f.header->width, f.header->height,
           (unsigned long long)f.header->sequence);
    pinhole_encoded_close(s);
    rc = pinhole_encoded_open(camera, PINHOLE_CODEC_PNG, &s);
    CHECK(rc == PINHOLE_ERR_TRANSPORT && strstr(pinhole_last_error(), "output.encode") != NULL,
          "no PNG stream: %s", pinhole_status_name(rc));
    return 0;
}

static int denied(const char *camera) {
    pinhole_subscriber *s = NULL;
    int rc = pinhole_subscriber_open(camera, &s);
    printf("DENIED %s: %s\n", pinhole_status_name(rc), pinhole_last_error());
    CHECK(rc == PINHOLE_ERR_ACCESS_DENIED, "%s", pinhole_status_name(rc));
    CHECK(strstr(pinhole_last_error(), "group `") != NULL, "the message names the group");
    return 0;
}

static int cmp_u64(const void *a, const void *b) {
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return x < y ? -1 : x > y;
}

static double median_us(uint64_t *v, long n) {
    qsort(v, (size_t)n, sizeof *v, cmp_u64);
    return (double)v[n / 2] / 1000.0;
}

/* Per frame: publish-to-return of a waiting next(), the cost of next() on a frame that is
 * already queued (try_next after the next frame surely arrived), and reading every pixel. */
static int bench(const char *camera, long count) {
    pinhole_subscriber *s = NULL;
    CHECK(pinhole_subscriber_open(camera, &s) == PINHOLE_OK, "open");
    uint64_t *wake = calloc((size_t)count, sizeof *wake), *call = calloc((size_t)count, sizeof *call),
             *read = calloc((size_t)count, sizeof *read);
    pinhole_frame *f = NULL;
    while (pinhole_subscriber_try_next(s, &f) == PINHOLE_OK) {
        pinhole_frame_release(f);
    }
    uint64_t sink = 0;
    uint32_t w = 0, h = 0;
    long done = 0;
    for (long attempt = 0; done < count && attempt < 20 * count; ++attempt) {
        while (pinhole_subscriber_try_next(s, &f) == PINHOLE_OK) {
            pinhole_frame_release(f);
        }
        CHECK(pinhole_subscriber_next(s, 10000, &f) == PINHOLE_OK, "next");
        uint64_t woke = now_ns() - pinhole_frame_header(f)->publish_monotonic_ns;
        pinhole_frame_release(f);
        struct timespec ts = {0, 100000000};
        nanosleep(&ts, NULL); /* longer than a frame interval at 20 fps: one is queued now */
        uint64_t t0 = now_ns();
        int rc = pinhole_subscriber_try_next(s, &f);
        uint64_t t1 = now_ns();
        if (rc == PINHOLE_TIMEOUT) {
            continue; /* the daemon ran slower than 10 fps this time */
        }
        CHECK(rc == PINHOLE_OK, "try_next: %s", pinhole_status_name(rc));
        const uint64_t *p = (const uint64_t *)pinhole_frame_data(f);
        size_t words = pinhole_frame_size(f) / 8;
        for (size_t k = 0; k < words; ++k) {
            sink += p[k];
        }
        uint64_t t2 = now_ns();
        w = pinhole_frame_width(f);
        h = pinhole_frame_height(f);
        pinhole_frame_release(f);
        wake[done] = woke;
        call[done] = t1 - t0;
        read[done] = t2 - t1;
        ++done;
    }
    CHECK(done == count, "%ld of %ld frames measured", done, count);
    printf("BENCH c %ux%u frames %ld: wake_us %.1f next_us %.2f read_us %.1f (sink %llu)\n", w, h, count,
           median_us(wake, count), median_us(call, count), median_us(read, count), (unsigned long long)(sink & 1));
    pinhole_subscriber_close(s);
    free(wake);
    free(call);
    free(read);
    return 0;
}

int main(int argc, char **argv) {
    if (argc >= 5 && strcmp(argv[1], "dump") == 0) return dump(argv[2], atol(argv[3]), argv[4]);
    if (argc >= 4 && strcmp(argv[1], "reconnect") == 0) return reconnect(argv[2], atol(argv[3]));
    if (argc >= 3 && strcmp(argv[1], "timeout") == 0) return timeout(argv[2]);
    if (argc >= 3 && strcmp(argv[1], "held") == 0) return held(argv[2]);
    if (argc >= 3 && strcmp(argv[1], "errors") == 0) return errors(argv[2]);
    if (argc >= 3 && strcmp(argv[1], "jpeg") == 0) return jpeg(argv[2]);
    if (argc >= 3 && strcmp(argv[1], "denied") == 0) return denied(argv[2]);
    if (argc >= 4 && strcmp(argv[1], "bench") == 0) return bench(argv[2], atol(argv[3]));
    fprintf(stderr, "usage: pinhole_test dump|reconnect|timeout|held|errors|jpeg|denied|bench CAMERA [ARGS]\n");
    return 2;
}
