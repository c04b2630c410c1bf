/* A subscriber of mocap/bench/frames and mocap/bench/stats that notes CLOCK_MONOTONIC as each
 * PUBLISH arrives, in C, so that the client side of mocapd's latency costs what VRPN's C++
 * client costs (bench/vrpn_beside.py; a Python client adds its own interpreter to every frame).
 *
 * Usage: mqtt_latency_client BROKER_PORT. MQTT 3.1.1 over TCP to 127.0.0.1, clean session,
 * QoS 0. Prints READY once subscribed; on SIGINT or SIGTERM prints one line per message, as
 * daemon_rig.read_subscriber reads them: "SEQ T_MONOTONIC" per frame, "STATS {json}" per
 * statistics message. The lines are kept in memory until then, so that writing them never
 * delays a read. */
#define _GNU_SOURCE /* memmem */
#include <errno.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <arpa/inet.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static volatile sig_atomic_t stop = 0;
static void on_signal(int sig) { (void)sig; stop = 1; }

static char *out;
static size_t out_len, out_cap;

/* One output line: ``head`` then ``n`` bytes of ``text``. */
static void keep(const char *head, const char *text, size_t n) {
    size_t h = strlen(head);
    if (out_len + h + n + 1 > out_cap) {
        out_cap = (out_len + h + n + 1) * 2;
        out = realloc(out, out_cap);
        if (!out) { perror("realloc"); exit(1); }
    }
    memcpy(out + out_len, head, h);
    memcpy(out + out_len + h, text, n);
    out_len += h + n;
    out[out_len++] = '\n';
}

static void send_all(int fd, const unsigned char *p, size_t n) {
    while (n) {
        ssize_t w = write(fd, p, n);
        if (w < 0) { perror("write"); exit(1); }
        p += w; n -= (size_t)w;
    }
}

static size_t put_str(unsigned char *p, const char *s) {
    size_t n = strlen(s);
    p[0] = (unsigned char)(n >> 8); p[1] = (unsigned char)n;
    memcpy(p + 2, s, n);
    return n + 2;
}

/* One message of a PUBLISH at QoS 0: the topic and the payload. */
static void on_publish(const unsigned char *body, size_t n, double t) {
    if (n < 2) return;
    size_t tlen = ((size_t)body[0] << 8) | body[1];
    if (2 + tlen > n) return;
    const char *topic = (const char *)body + 2;
    const char *payload = topic + tlen;
    size_t plen = n - 2 - tlen;
    char line[64];
    if (tlen >= 7 && memcmp(topic + tlen - 7, "/frames", 7) == 0) {
        const char *s = memmem(payload, plen, "\"seq\":", 6);
        if (!s) return;
        long seq = strtol(s + 6, NULL, 10);
        int k = snprintf(line, sizeof line, "%ld %.9f", seq, t);
        keep("", line, (size_t)k);
    } else {
        keep("STATS ", payload, plen);
    }
}

int main(int argc, char **argv) {
    if (argc != 2) { fprintf(stderr, "usage: %s BROKER_PORT\n", argv[0]); return 2; }
    struct sigaction sa = {0};
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in addr = {0};
    addr.sin_family = AF_INET;
    addr.sin_port = htons((unsigned short)atoi(argv[1]));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (connect(fd, (struct sockaddr *)&addr, sizeof addr) < 0) { perror("connect"); return 1; }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);

    unsigned char pkt[256];
    size_t n = 2;  /* CONNECT: fixed header, then protocol name, level 4, clean session */
    n += put_str(pkt + n, "MQTT");
    pkt[n++] = 4; pkt[n++] = 0x02; pkt[n++] = 0; pkt[n++] = 0; /* no keep-alive */
    n += put_str(pkt + n, "mocapd-bench-c-subscriber");
    pkt[0] = 0x10; pkt[1] = (unsigned char)(n - 2);
    send_all(fd, pkt, n);
    n = 2;  /* SUBSCRIBE, packet id 1, both topics at QoS 0 */
    pkt[n++] = 0; pkt[n++] = 1;
    n += put_str(pkt + n, "mocap/bench/frames"); pkt[n++] = 0;
    n += put_str(pkt + n, "mocap/bench/stats"); pkt[n++] = 0;
    pkt[0] = 0x82; pkt[1] = (unsigned char)(n - 2);
    send_all(fd, pkt, n);

    size_t cap = 1 << 20, have = 0;
    unsigned char *buf = malloc(cap);
    while (!stop) {
        ssize_t r = read(fd, buf + have, cap - have);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) break;
        struct timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts);
        double t = (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
        have += (size_t)r;
        size_t at = 0;
        for (;;) {  /* every whole packet in the buffer */
            size_t len = 0, i = at + 1;
            int shift = 0, whole = 0;
            while (i < have && shift <= 21) {
                len |= (size_t)(buf[i] & 0x7F) << shift;
                if (!(buf[i++] & 0x80)) { whole = 1; break; }
                shift += 7;
            }
            if (!whole || i + len > have) break;
            unsigned char type = buf[at] >> 4;
            if (type == 3) on_publish(buf + i, len, t);
            else if (type == 9) { printf("READY\n"); fflush(stdout); }
            at = i + len;
        }
        memmove(buf, buf + at, have - at);
        have -= at;
        if (have == cap) { cap *= 2; buf = realloc(buf, cap); }
    }
    fwrite(out, 1, out_len, stdout);
    fflush(stdout);
    return 0;
}
