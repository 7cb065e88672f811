/* A libgps client (gpsd's C library): connects to HOST PORT, watches, and prints the heading
 * of COUNT ATT reports ("heading 123.456 device skycompass"), then exits 0. Exits 1 when
 * the connection fails or nothing arrives within 30 s.
 *
 * Build: cc -o att_client att_client.c -lgps
 */
#include <errno.h>
#include <gps.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

int main(int argc, char **argv) {
    struct gps_data_t data;
    int want, seen = 0;
    time_t deadline;

    if (argc != 4) {
        fprintf(stderr, "usage: %s HOST PORT COUNT\n", argv[0]);
        return 2;
    }
    want = atoi(argv[3]);
    if (gps_open(argv[1], argv[2], &data) != 0) {
        fprintf(stderr, "gps_open: %s\n", gps_errstr(errno));
        return 1;
    }
    (void)gps_stream(&data, WATCH_ENABLE | WATCH_JSON, NULL);
    deadline = time(NULL) + 30;
    while (seen < want && time(NULL) < deadline) {
        if (!gps_waiting(&data, 1000000)) {
            continue;
        }
        if (gps_read(&data, NULL, 0) == -1) {
            fprintf(stderr, "gps_read failed\n");
            return 1;
        }
        if ((data.set & ATTITUDE_SET) && isfinite(data.attitude.heading)) {
            printf("heading %.3f device %s\n", data.attitude.heading, data.dev.path);
            fflush(stdout);
            seen++;
        }
        if (data.set & VERSION_SET) {
            printf("version %s proto %d.%d\n", data.version.release, data.version.proto_major,
                   data.version.proto_minor);
        }
        data.set = 0;
    }
    (void)gps_stream(&data, WATCH_DISABLE, NULL);
    (void)gps_close(&data);
    return seen >= want ? 0 : 1;
}
