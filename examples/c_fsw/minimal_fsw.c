/* minimal_fsw.c - the smallest flight software that passes the bench's serial protocol.
 *
 * Speaks docs/ICD.md "serial" framing: COBS(id LE16 + message + CRC-16 over both) + 0x00,
 * every message ending in its own CRC-16/CCITT-FALSE. Protocol: Hello, Ack(READY); per Sync(n)
 * one FswSample per ImuPull seen (new/stale/skipped from the IMU time tag, time tag = pull MET,
 * no rate - the Build 4.7 tagging), FswSecond(n), Ack(n); Stop(n) -> Ack(n), exit 0.
 * Closed loop (docs/ICD.md section 6): one WheelCmd(n, j) per Cycle(n, j), here zero torque
 * (the spacecraft coasts): put a control law in on_cycle(). Only libc. Build: make (or cc -O2 -o minimal_fsw minimal_fsw.c). Run with HIL_SERIAL_URL=<tty>.
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <unistd.h>

enum { ID_IMU_PULL = 0x100, ID_SYNC = 0x7F0, ID_ACK = 0x7F1, ID_HELLO = 0x7F2, ID_STOP = 0x7F3,
       ID_FSW_SAMPLE = 0x200, ID_FSW_SECOND = 0x210,
       ID_SUN = 0x120, ID_TACH = 0x130, ID_GROUND = 0x150, ID_CYCLE = 0x7F4, ID_WHEEL_CMD = 0x300 };
enum { SIZE_IMU_PULL = 38, SIZE_IMU = 24, SIZE_SECOND = 6, SIZE_AST = 34,
       SIZE_SUN = 8, SIZE_TACH = 28, SIZE_GROUND = 26, SIZE_CYCLE = 7, SIZE_WHEEL_CMD = 24 };
enum { MODE_EA = 0 };
enum { SAMPLE_NEW = 0x01, SAMPLE_STALE = 0x02, SAMPLE_SKIPPED = 0x04, SAMPLE_TAG_VALID = 0x20 };
#define READY_SECOND 0xFFFFFFFFu
#define COUNTS_PER_MESSAGE 2500u
#define MAX_PULLS 1024
#define MAX_FRAME 64

typedef struct { uint32_t pull_seq; uint8_t flags, n_skipped; double met; } sample_t;

static int fd;
static sample_t samples[MAX_PULLS];
static int n_samples;
static uint32_t stale, skipped, corrupted, lost, messages_in_second;
static int have_tag, have_pull;
static uint16_t last_tag;
static uint32_t last_pull;

/* --- bytes ------------------------------------------------------------------------------ */
static uint16_t crc16(const uint8_t *p, size_t n) {            /* CRC-16/CCITT-FALSE */
    uint16_t crc = 0xFFFF;
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (int i = 0; i < 8; i++) crc = crc & 0x8000 ? (uint16_t)(crc << 1) ^ 0x1021 : (uint16_t)(crc << 1);
    }
    return crc;
}
static uint32_t get_u32(const uint8_t *p) { return p[0] | p[1] << 8 | p[2] << 16 | (uint32_t)p[3] << 24; }
static uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | p[1] << 8); }
static double get_f64(const uint8_t *p) {
    uint64_t u = 0; double d;
    for (int i = 7; i >= 0; i--) u = u << 8 | p[i];
    memcpy(&d, &u, 8);
    return d;
}
static uint8_t *put_u(uint8_t *p, uint64_t v, int n) { for (int i = 0; i < n; i++, v >>= 8) *p++ = (uint8_t)v; return p; }
static uint8_t *put_f64(uint8_t *p, double d) { uint64_t u; memcpy(&u, &d, 8); return put_u(p, u, 8); }
static uint8_t *put_f32(uint8_t *p, float f) { uint32_t u; memcpy(&u, &f, 4); return put_u(p, u, 4); }
static int check(const uint8_t *m, size_t n) { return n >= 2 && crc16(m, n - 2) == get_u16(m + n - 2); }

/* COBS: each code byte gives the distance to the next zero (0xFF: 254 bytes, no zero). */
static size_t cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t code_at = 0, o = 1; uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i]) { out[o++] = in[i]; code++; }
        if (!in[i] || code == 0xFF) { out[code_at] = code; code_at = o++; code = 1; }
    }
    out[code_at] = code;
    return o;
}
static long cobs_decode(const uint8_t *in, size_t n, uint8_t *out) {   /* -1 if malformed */
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0 || i + code - 1 > n) return -1;
        for (int k = 1; k < code; k++) out[o++] = in[i++];
        if (code < 0xFF && i < n) out[o++] = 0;
    }
    return (long)o;
}

/* --- link ------------------------------------------------------------------------------- */
static void send_msg(uint16_t id, uint8_t *msg, size_t n) {    /* msg has 2 spare bytes for its CRC */
    uint8_t raw[MAX_FRAME], enc[MAX_FRAME + 4];
    put_u(msg + n - 2, crc16(msg, n - 2), 2);
    put_u(raw, id, 2);
    memcpy(raw + 2, msg, n);
    put_u(raw + 2 + n, crc16(raw, n + 2), 2);
    size_t len = cobs_encode(raw, n + 4, enc);
    enc[len++] = 0;
    for (size_t done = 0; done < len;) {
        ssize_t w = write(fd, enc + done, len - done);
        if (w < 0 && errno != EINTR) { perror("write"); exit(2); }
        if (w > 0) done += (size_t)w;
    }
}
static void send_u32(uint16_t id, uint32_t v) { uint8_t m[6]; put_u(m, v, 4); send_msg(id, m, 6); }

/* One delimited chunk: the whole of it, or a frame at its tail (garbage ahead of a frame).
 * Returns the raw length (id + message + link CRC) or -1. */
static long unframe(const uint8_t *chunk, size_t n, uint8_t *raw) {
    static const size_t sizes[] = {38, 34, 6, 26, 32, 36, 8, 28, 7};   /* messages either way */
    long len = cobs_decode(chunk, n, raw);
    if (len >= 4 && check(raw, (size_t)len)) return len;
    for (size_t i = 0; i < sizeof sizes / sizeof *sizes; i++) {
        size_t enc = sizes[i] + 5;
        if (enc >= n) continue;
        len = cobs_decode(chunk + n - enc, enc, raw);
        if (len >= 4 && check(raw, (size_t)len)) return len;
    }
    return -1;
}

/* --- protocol --------------------------------------------------------------------------- */
static void on_pull(const uint8_t *m) {
    const uint8_t *imu = m + 12;
    sample_t s = { get_u32(m), SAMPLE_TAG_VALID, 0, get_f64(m + 4) };
    if (have_pull && s.pull_seq != last_pull + 1) lost += s.pull_seq - last_pull - 1;
    have_pull = 1; last_pull = s.pull_seq;
    if (!check(imu, SIZE_IMU)) { corrupted++; return; }
    uint16_t tag = get_u16(imu + 4);
    /* messages put since the last one read: the 16-bit tag advances 2,500 counts per message */
    uint32_t n = have_tag ? ((uint16_t)(tag - last_tag) + COUNTS_PER_MESSAGE / 2) / COUNTS_PER_MESSAGE : 1;
    have_tag = 1; last_tag = tag;
    messages_in_second += n;
    if (n == 0) { s.flags |= SAMPLE_STALE; stale++; }
    else {
        s.flags |= SAMPLE_NEW;
        if (n > 1) { s.flags |= SAMPLE_SKIPPED; s.n_skipped = (uint8_t)(n - 1); skipped += n - 1; }
    }
    if (n_samples < MAX_PULLS) samples[n_samples++] = s;
}

static void on_sync(uint32_t second) {
    for (int i = 0; i < n_samples; i++) {
        uint8_t m[32], *p = m;
        p = put_u(p, samples[i].pull_seq, 4);
        *p++ = samples[i].flags; *p++ = samples[i].n_skipped;
        p = put_f64(p, samples[i].met);
        for (int k = 0; k < 4; k++) p = put_f32(p, 0.0f);      /* dt, rate x y z: no rate */
        send_msg(ID_FSW_SAMPLE, m, sizeof m);
    }
    uint8_t m[36], *p = m;
    p = put_u(p, second, 4);
    *p++ = (uint8_t)(messages_in_second > 255 ? 255 : messages_in_second);
    *p++ = 0;                                                   /* status: none */
    p = put_u(p, stale, 4); p = put_u(p, skipped, 4); p = put_u(p, 0, 4);
    p = put_u(p, corrupted, 4); p = put_u(p, lost, 4);
    p = put_f32(p, NAN); p = put_f32(p, NAN);                   /* no drift estimate */
    send_msg(ID_FSW_SECOND, m, sizeof m);
    send_u32(ID_ACK, second);
    n_samples = 0; messages_in_second = 0;
}

/* Closed loop: the answer to Cycle(second, cycle), torques applied over the next cycle. */
static void on_cycle(uint32_t second, uint8_t cycle) {
    uint8_t m[SIZE_WHEEL_CMD], *p = m;
    p = put_u(p, second, 4);
    *p++ = cycle; *p++ = MODE_EA;
    for (int k = 0; k < 4; k++) p = put_f32(p, 0.0f);          /* motor torque, N m: none */
    send_msg(ID_WHEEL_CMD, m, sizeof m);
}

static size_t expected_size(uint16_t id) {
    switch (id) {
    case ID_IMU_PULL: return SIZE_IMU_PULL;
    case ID_SYNC: case ID_STOP: return SIZE_SECOND;
    case 0x110: case 0x111: return SIZE_AST;
    case ID_SUN: return SIZE_SUN;
    case ID_TACH: return SIZE_TACH;
    case ID_GROUND: return SIZE_GROUND;
    case ID_CYCLE: return SIZE_CYCLE;
    default: return 0;
    }
}

/* Returns 1 when Stop has been answered. */
static int on_message(const uint8_t *raw, long len) {
    uint16_t id = get_u16(raw);
    const uint8_t *m = raw + 2;
    size_t n = (size_t)len - 4;
    size_t want = expected_size(id);
    if (want == 0 || n != want || !check(m, n)) { corrupted++; return 0; }
    if (id == ID_IMU_PULL) on_pull(m);
    else if (id == ID_SYNC) on_sync(get_u32(m));
    else if (id == ID_CYCLE) on_cycle(get_u32(m), m[4]);
    else if (id == ID_STOP) { send_u32(ID_ACK, get_u32(m)); return 1; }
    return 0;                                         /* trackers, Sun sensor, tachs, ground: not used here */
}

static void open_link(const char *path) {
    struct termios t;
    fd = open(path, O_RDWR | O_NOCTTY);
    if (fd < 0) { perror(path); exit(2); }
    if (tcgetattr(fd, &t) == 0) { cfmakeraw(&t); tcsetattr(fd, TCSANOW, &t); }   /* no echo, no translation */
}

int main(void) {
    const char *path = getenv("HIL_SERIAL_URL");
    if (!path || !*path) { fprintf(stderr, "HIL_SERIAL_URL is not set (a tty path)\n"); return 2; }
    open_link(path);
    uint8_t hello[26] = "minimal_fsw.c 1.0";
    send_msg(ID_HELLO, hello, sizeof hello);
    send_u32(ID_ACK, READY_SECOND);

    uint8_t buf[4096], chunk[256], raw[256];
    size_t used = 0;
    for (;;) {
        ssize_t r = read(fd, buf, sizeof buf);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) { fprintf(stderr, "link closed\n"); return 3; }
        for (ssize_t i = 0; i < r; i++) {
            if (buf[i] != 0) {                       /* keep the tail: a frame is < 256 bytes */
                if (used == sizeof chunk) { memmove(chunk, chunk + 1, --used); }
                chunk[used++] = buf[i];
                continue;
            }
            if (used == 0) continue;
            long len = unframe(chunk, used, raw);
            used = 0;
            if (len < 0) { corrupted++; continue; }
            if (on_message(raw, len)) return 0;
        }
    }
}
