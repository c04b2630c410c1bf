// A VRPN tracker client that notes when each report arrives, for bench/vrpn_beside.py.
//
// Usage: vrpn_latency_client Tracker0@localhost:PORT
//
// It registers a vrpn_Tracker_Remote change handler and, per position report, keeps
// "R sensor x y z t" in memory (x y z in metres as VRPN sends them, %.17g so the doubles come
// back exactly; t is clock_gettime(CLOCK_MONOTONIC) in seconds, the clock Python's
// time.monotonic() reads). Printing while reports come in could block on the pipe and delay
// the reads, so everything is written to stdout at SIGTERM or SIGINT. The loop waits in
// select() on the connection's sockets (vrpn_Connection::mainloop with a timeout), so a
// report is handled when it arrives, not at the next turn of a sleeping loop.

#include <signal.h>
#include <stdio.h>
#include <time.h>

#include <vector>

#include "vrpn_Connection.h"
#include "vrpn_Shared.h"
#include "vrpn_Tracker.h"

namespace {

struct Report {
    int sensor;
    double pos[3];
    double t;
};

volatile sig_atomic_t done = 0;

void on_signal(int) { done = 1; }

void VRPN_CALLBACK on_report(void *userdata, const vrpn_TRACKERCB info)
{
    timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    Report r;
    r.sensor = info.sensor;
    r.pos[0] = info.pos[0];
    r.pos[1] = info.pos[1];
    r.pos[2] = info.pos[2];
    r.t = ts.tv_sec + ts.tv_nsec * 1e-9;
    static_cast<std::vector<Report> *>(userdata)->push_back(r);
}

} // namespace

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s Tracker0@localhost:PORT\n", argv[0]);
        return 2;
    }
    std::vector<Report> reports;
    reports.reserve(1 << 20);
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    vrpn_Tracker_Remote tracker(argv[1]);
    tracker.register_change_handler(&reports, on_report);
    vrpn_Connection *connection = tracker.connectionPtr();
    while (!done) {
        if (connection->connected()) {
            timeval timeout = {0, 100000};
            connection->mainloop(&timeout);  // waits for a message, at most 0.1 s
        } else {
            vrpn_SleepMsecs(10);
        }
        tracker.mainloop();
    }
    for (const Report &r : reports) {
        printf("R %d %.17g %.17g %.17g %.9f\n", r.sensor, r.pos[0], r.pos[1], r.pos[2], r.t);
    }
    fflush(stdout);
    return 0;
}
