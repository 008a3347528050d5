/* A simulated robot running the firmware core on Linux, on a pseudo-terminal of its own.
 *
 *     dacoop_robot_sim [ROBOT_ID]      (default 1)
 *
 * It prints the pty's path (/dev/pts/N) on stdout; a host opens that path as it would open
 * /dev/ttyUSB0. The wheels the core commands drive a differential-drive model of the robot
 * (the kinematics of dacoop/robots/fake_robot.py), whose heading and turn rate are the
 * core's measurements. stderr gets one line per event, times in s since start:
 *     rx t_s=T type=N last_seq=N                              a frame the core accepted
 *     pose t_s=T state=S x_m=X y_m=Y theta_rad=A speed_mps=V  with each Telemetry frame
 *     stats frames_ok=N crc_errors=N ...                      at SIGINT or SIGTERM, then exit 0
 */
#define _XOPEN_SOURCE 700

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "../dacoop_robot.h"

#define SUBSTEP_S 0.005  /* longest control and integration step, as the Python fake's */
#define BATTERY_V 7.4f

/* The simulated robot's true pose: m, rad counter-clockwise from +x, rad/s. */
typedef struct {
    double x_m, y_m, theta_rad, turn_rate_radps;
} body;

static volatile sig_atomic_t running = 1;

static void on_signal(int signal_number) {
    (void)signal_number;
    running = 0;
}

static double now_s(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* Opens a pty in raw mode (no echo, no line editing: all 256 byte values pass) and returns
 * its master, non-blocking; the slave stays open so the master never reads EIO between hosts. */
static int open_pty(const char **slave_path) {
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    if (master < 0 || grantpt(master) || unlockpt(master) || !(*slave_path = ptsname(master)))
        return -1;
    int slave = open(*slave_path, O_RDWR | O_NOCTTY);
    struct termios t;
    if (slave < 0 || tcgetattr(slave, &t))
        return -1;
    t.c_iflag &= (tcflag_t)~(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON);
    t.c_oflag &= (tcflag_t)~OPOST;
    t.c_lflag &= (tcflag_t)~(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
    t.c_cflag &= (tcflag_t)~(CSIZE | PARENB);
    t.c_cflag |= CS8;
    if (tcsetattr(slave, TCSANOW, &t) || fcntl(master, F_SETFL, O_NONBLOCK))
        return -1;
    return master;
}

/* Differential drive: the wheel speeds give the forward speed and the turn rate. */
static void move(body *b, const dr_robot *r, double h) {
    double speed = 0.5 * (r->wheel_left_mps + r->wheel_right_mps);
    double turn = (r->wheel_right_mps - r->wheel_left_mps) / r->params.wheel_base_m;
    double mid = b->theta_rad + 0.5 * turn * h;
    b->x_m += speed * cos(mid) * h;
    b->y_m += speed * sin(mid) * h;
    b->theta_rad = remainder(b->theta_rad + turn * h, 2.0 * M_PI);
    b->turn_rate_radps = turn;
}

/* Sends the Telemetry due. Like a UART, it drops what the line cannot take at once. */
static void send_telemetry(int master, dr_robot *r, const body *b, double t_s) {
    uint8_t frame[DR_TELEMETRY_FRAME_BYTES];
    uint8_t n;
    while ((n = dr_take_telemetry(r, frame)) > 0) {
        if (write(master, frame, n) < 0 && errno != EAGAIN)
            perror("write");
        fprintf(stderr, "pose t_s=%.4f state=%d x_m=%.4f y_m=%.4f theta_rad=%.4f speed_mps=%.3f\n",
                t_s, (int)r->state, b->x_m, b->y_m, b->theta_rad, (double)r->speed_mps);
    }
}

int main(int argc, char **argv) {
    long id = 1;
    if (argc == 2) {
        char *end;
        id = strtol(argv[1], &end, 10);
        if (end == argv[1] || *end)
            id = -1;
    }
    if (argc > 2 || id < 0 || id >= DR_BROADCAST_ID) {
        fprintf(stderr, "usage: %s [ROBOT_ID 0..254]\n", argv[0]);
        return 2;
    }
    const char *slave_path = NULL;
    int master = open_pty(&slave_path);
    if (master < 0) {
        perror("pty");
        return 1;
    }
    printf("%s\n", slave_path);
    fflush(stdout);
    struct sigaction stop = {.sa_handler = on_signal};
    sigaction(SIGINT, &stop, NULL);
    sigaction(SIGTERM, &stop, NULL);

    dr_robot robot;
    dr_init(&robot, (uint8_t)id, 0.0f);
    robot.battery_v = BATTERY_V;
    body b = {0.0, 0.0, 0.0, 0.0};
    double last = now_s(), t_s = 0.0;
    while (running) {
        struct pollfd port = {.fd = master, .events = POLLIN};
        int ready = poll(&port, 1, (int)(SUBSTEP_S * 1000));
        if (ready < 0 && errno != EINTR) {
            perror("poll");
            return 1;
        }
        /* Catch up with the clock in equal substeps, however late this wake-up. */
        double now = now_s(), dt = now - last;
        int steps = (int)ceil(dt / SUBSTEP_S - 1e-9);
        steps = steps < 1 ? 1 : steps;
        last = now;
        for (int i = 0; i < steps; i++) {
            double h = dt / steps;
            dr_tick(&robot, (float)h, (float)b.theta_rad, (float)b.turn_rate_radps);
            move(&b, &robot, h);
            t_s += h;
            send_telemetry(master, &robot, &b, t_s);
        }
        if (ready > 0 && (port.revents & POLLIN)) {
            uint8_t data[256];
            ssize_t n = read(master, data, sizeof data);
            for (ssize_t i = 0; i < n; i++) {
                uint8_t type = dr_feed(&robot, data[i]);
                if (type)
                    fprintf(stderr, "rx t_s=%.4f type=%u last_seq=%u\n", t_s, type, robot.last_seq);
            }
            send_telemetry(master, &robot, &b, t_s);
        }
    }
    const dr_stats *s = &robot.stats;
    fprintf(stderr,
            "stats frames_ok=%lu crc_errors=%lu bad_length=%lu unknown_type=%lu bad_version=%lu "
            "bad_value=%lu oversize=%lu\n",
            (unsigned long)s->frames_ok, (unsigned long)s->crc_errors, (unsigned long)s->bad_length,
            (unsigned long)s->unknown_type, (unsigned long)s->bad_version,
            (unsigned long)s->bad_value, (unsigned long)s->oversize);
    return 0;
}
