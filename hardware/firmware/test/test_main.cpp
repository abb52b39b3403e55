// Host unit tests of the firmware core (g++, no mbed): the shared protocol vectors
// (hardware/protocol_vectors.txt, the same file tests/test_protocol.py reads) and the device logic
// on a fake HAL with a fake clock.
//
//   usage: fwtest PATH/TO/protocol_vectors.txt
//   prints "vectors: N passed, M failed", "device: N checks passed, M failed"; exit 0 iff all pass.
//   fwtest --vectors-only FILE checks just the vectors of FILE (same format; generated ones).
//   fwtest --device-script FILE replays a script (see run_script) for the differential test.
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/device.h"
#include "../core/protocol.h"

using namespace softpneu;

namespace {

int g_pass = 0;
int g_fail = 0;
const char* g_test = "";

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        if (cond) {                                                                        \
            ++g_pass;                                                                      \
        } else {                                                                           \
            ++g_fail;                                                                      \
            std::printf("FAIL %s (%s:%d): %s\n", g_test, __FILE__, __LINE__, #cond);       \
        }                                                                                  \
    } while (0)

std::string trim(const std::string& s) {
    const size_t a = s.find_first_not_of(" \t\r\n");
    if (a == std::string::npos) return "";
    const size_t b = s.find_last_not_of(" \t\r\n");
    return s.substr(a, b - a + 1);
}

std::vector<uint8_t> from_hex(const std::string& s) {
    std::vector<uint8_t> out;
    std::istringstream in(s);
    std::string tok;
    while (in >> tok) out.push_back(static_cast<uint8_t>(std::strtoul(tok.c_str(), nullptr, 16)));
    return out;
}

std::vector<unsigned long> ints(const std::string& s, char sep = ',') {
    std::vector<unsigned long> out;
    std::stringstream in(s);
    std::string tok;
    while (std::getline(in, tok, sep)) out.push_back(std::strtoul(tok.c_str(), nullptr, 0));
    return out;
}

const std::map<std::string, MsgType> kTypes = {
    {"HELLO", MsgType::Hello}, {"ARM", MsgType::Arm},     {"DISARM", MsgType::Disarm},
    {"COMMAND", MsgType::Command}, {"CLEAR_FAULT", MsgType::ClearFault}, {"INFO", MsgType::Info},
    {"STATE", MsgType::State}, {"NACK", MsgType::Nack},
};

// The message an expected-decode column describes (fields as in tests/test_protocol.py).
bool expected_message(const std::string& kind, std::map<std::string, std::string>& f, Message* m) {
    auto it = kTypes.find(kind);
    if (it == kTypes.end()) return false;
    m->type = it->second;
    m->seq = static_cast<uint16_t>(std::strtoul(f["seq"].c_str(), nullptr, 10));
    switch (m->type) {
        case MsgType::Hello: m->protocol = static_cast<uint8_t>(std::stoul(f["protocol"])); break;
        case MsgType::Nack: m->reason = static_cast<uint8_t>(std::stoul(f["reason"])); break;
        case MsgType::Command: {
            auto v = ints(f["servo"]);
            m->channels = static_cast<uint8_t>(v.size());
            for (size_t i = 0; i < v.size() && i < kMaxChannels; ++i) m->servo_us[i] = static_cast<uint16_t>(v[i]);
            break;
        }
        case MsgType::Info: {
            m->protocol = static_cast<uint8_t>(std::stoul(f["protocol"]));
            auto fw = ints(f["firmware"], '.');
            for (size_t i = 0; i < 3 && i < fw.size(); ++i) m->firmware[i] = static_cast<uint8_t>(fw[i]);
            m->board_id = static_cast<uint32_t>(std::strtoul(f["board"].c_str(), nullptr, 16));
            m->watchdog_ms = static_cast<uint16_t>(std::stoul(f["watchdog_ms"]));
            m->channels = static_cast<uint8_t>(std::stoul(f["channels"]));
            m->servo_min_us = static_cast<uint16_t>(std::stoul(f["servo_min"]));
            m->servo_max_us = static_cast<uint16_t>(std::stoul(f["servo_max"]));
            m->hard_limit_counts = static_cast<uint16_t>(std::stoul(f["hard_limit"]));
            break;
        }
        case MsgType::State: {
            m->t_us = static_cast<uint32_t>(std::stoul(f["t_us"]));
            m->flags = static_cast<uint16_t>(std::strtoul(f["flags"].c_str(), nullptr, 16));
            m->rx_errors = static_cast<uint16_t>(std::stoul(f["rx_errors"]));
            auto p = ints(f["pressure"]);
            auto s = ints(f["servo"]);
            m->channels = static_cast<uint8_t>(p.size());
            for (size_t i = 0; i < p.size() && i < kMaxChannels; ++i) m->pressure[i] = static_cast<uint16_t>(p[i]);
            for (size_t i = 0; i < s.size() && i < kMaxChannels; ++i) m->servo_us[i] = static_cast<uint16_t>(s[i]);
            break;
        }
        default: break;
    }
    return true;
}

bool same(const Message& a, const Message& b) {
    if (a.type != b.type || a.seq != b.seq) return false;
    switch (a.type) {
        case MsgType::Hello: return a.protocol == b.protocol;
        case MsgType::Nack: return a.reason == b.reason;
        case MsgType::Arm:
        case MsgType::Disarm:
        case MsgType::ClearFault: return true;
        case MsgType::Command:
            return a.channels == b.channels && std::memcmp(a.servo_us, b.servo_us, 2 * a.channels) == 0;
        case MsgType::Info:
            return a.protocol == b.protocol && std::memcmp(a.firmware, b.firmware, 3) == 0 &&
                   a.board_id == b.board_id && a.watchdog_ms == b.watchdog_ms && a.channels == b.channels &&
                   a.servo_min_us == b.servo_min_us && a.servo_max_us == b.servo_max_us &&
                   a.hard_limit_counts == b.hard_limit_counts;
        case MsgType::State:
            return a.t_us == b.t_us && a.flags == b.flags && a.rx_errors == b.rx_errors && a.channels == b.channels &&
                   std::memcmp(a.pressure, b.pressure, 2 * a.channels) == 0 &&
                   std::memcmp(a.servo_us, b.servo_us, 2 * a.channels) == 0;
    }
    return false;
}

// Returns the number of vectors that passed; *failed gets the others.
int run_vectors(const char* path, int* failed, int* total) {
    std::ifstream in(path);
    if (!in) {
        std::printf("cannot read %s\n", path);
        *failed = 1;
        return 0;
    }
    int ok = 0;
    std::string line;
    while (std::getline(in, line)) {
        if (trim(line).empty() || trim(line)[0] == '#') continue;
        ++*total;
        const size_t a = line.find('|');
        const size_t b = line.find('|', a + 1);
        const std::string name = trim(line.substr(0, a));
        const std::vector<uint8_t> frame = from_hex(line.substr(a + 1, b - a - 1));
        std::istringstream ex(trim(line.substr(b + 1)));
        std::string kind;
        ex >> kind;
        std::map<std::string, std::string> fields;
        std::string tok;
        std::string reason;
        while (ex >> tok) {
            const size_t eq = tok.find('=');
            if (eq == std::string::npos) reason = tok;
            else fields[tok.substr(0, eq)] = tok.substr(eq + 1);
        }
        bool pass = !frame.empty() && frame.back() == 0;
        for (size_t i = 0; pass && i + 1 < frame.size(); ++i) pass = frame[i] != 0;
        Message got;
        bool seq_ok = false;
        const FrameError e = pass ? decode(frame.data(), frame.size() - 1, &got, &seq_ok) : FrameError::Cobs;
        if (kind == "ERROR") {
            pass = pass && reason == frame_error_name(e);
        } else {
            Message want;
            pass = pass && e == FrameError::Ok && expected_message(kind, fields, &want) && same(got, want);
            uint8_t buf[kMaxFrame];
            const size_t n = encode(want, buf, sizeof buf);
            pass = pass && n == frame.size() && std::memcmp(buf, frame.data(), n) == 0;
        }
        if (pass) ++ok;
        else std::printf("FAIL vector %s: decode gave %s\n", name.c_str(), frame_error_name(e));
    }
    *failed = *total - ok;
    return ok;
}

// --- the device on a fake board ---------------------------------------------------------------
struct FakeHal : Hal {
    uint32_t t = 0;
    uint16_t servo[kMaxChannels] = {};
    int servo_writes = 0;
    uint16_t adc[kMaxChannels] = {2000, 2000, 2000, 2000};
    // optional per-read sequence on channel 0 (spikes for the median)
    std::vector<uint16_t> seq0;
    size_t seq0_at = 0;
    std::vector<uint8_t> out;

    void servo_write_us(uint8_t ch, uint16_t us) override {
        servo[ch] = us;
        ++servo_writes;
    }
    uint16_t adc_read(uint8_t ch) override {
        if (ch == 0 && !seq0.empty()) return seq0[seq0_at++ % seq0.size()];
        return adc[ch];
    }
    uint32_t now_us() override { return t; }
    void tx(const uint8_t* d, size_t n) override { out.insert(out.end(), d, d + n); }

    // every frame the device sent since the last call
    std::vector<Message> frames() {
        std::vector<Message> msgs;
        size_t start = 0;
        for (size_t i = 0; i < out.size(); ++i) {
            if (out[i] != 0) continue;
            Message m;
            if (decode(out.data() + start, i - start, &m) == FrameError::Ok) msgs.push_back(m);
            else msgs.push_back(Message{});  // type Hello seq 0: never a device answer, fails checks
            start = i + 1;
        }
        out.clear();
        return msgs;
    }
};

struct Rig {
    FakeHal hal;
    Config cfg;
    Device dev;
    explicit Rig(Config c = Config(), bool hw_reset = false) : cfg(c), dev(hal, cfg, hw_reset) {
        hal.t = 1000;
        dev.begin();
    }
    void advance_ms(uint32_t ms) {  // the main loop polling every 1 ms
        for (uint32_t i = 0; i < ms; ++i) {
            hal.t += 1000;
            dev.poll();
        }
    }
    // send one message, return the single answer (a default Message if none or several)
    Message ask(Message m) {
        uint8_t buf[kMaxFrame];
        const size_t n = encode(m, buf, sizeof buf);
        dev.rx(buf, n);
        auto f = hal.frames();
        return f.size() == 1 ? f[0] : Message{};
    }
    Message simple(MsgType t, uint16_t seq) {
        Message m;
        m.type = t;
        m.seq = seq;
        return ask(m);
    }
    Message command(uint16_t seq, std::vector<uint16_t> us) {
        Message m;
        m.type = MsgType::Command;
        m.seq = seq;
        m.channels = static_cast<uint8_t>(us.size());
        for (size_t i = 0; i < us.size(); ++i) m.servo_us[i] = us[i];
        return ask(m);
    }
};

bool is_nack(const Message& m, uint16_t seq, Nack r) {
    return m.type == MsgType::Nack && m.seq == seq && m.reason == static_cast<uint8_t>(r);
}
bool is_state(const Message& m, uint16_t seq) { return m.type == MsgType::State && m.seq == seq; }

void test_cobs_crc() {
    g_test = "cobs_crc";
    const uint8_t check[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
    CHECK(crc16(check, sizeof check) == 0x29B1);  // the catalogue check value of CCITT-FALSE
    uint8_t in[300], enc[310], dec[300];
    for (size_t n = 0; n <= sizeof in; n += 1) {
        for (size_t i = 0; i < n; ++i) in[i] = static_cast<uint8_t>((i * 37 + n) % 5 == 0 ? 0 : i * 7 + 1);
        const size_t k = cobs_encode(in, n, enc, sizeof enc);
        bool ok = k > 0 && std::memchr(enc, 0, k) == nullptr;
        size_t m = 0;
        ok = ok && cobs_decode(enc, k, dec, sizeof dec, &m) && m == n && std::memcmp(in, dec, n) == 0;
        if (!ok) {
            CHECK(ok);
            std::printf("  at n=%zu\n", n);
            return;
        }
    }
    CHECK(true);
    uint8_t small[4];
    CHECK(cobs_encode(in, 10, small, sizeof small) == 0);  // no overrun of a short buffer
}

void test_boot_safe() {
    g_test = "boot_safe";
    Config c;
    c.channels = 2;
    Rig r(c);
    CHECK(r.hal.servo[0] == 750 && r.hal.servo[1] == 750);
    CHECK(r.dev.flags() == flag::kBoot);
    Message st = r.simple(MsgType::Disarm, 1);
    CHECK(is_state(st, 1) && st.flags == flag::kBoot && st.channels == 2 && st.servo_us[0] == 750);
    CHECK(st.pressure[0] == 2000 && st.t_us == r.hal.t);
    CHECK(is_nack(r.command(2, {1500, 1500}), 2, Nack::NotArmed));
    CHECK(r.hal.servo[0] == 750 && !r.dev.armed());
    // no watchdog while disarmed
    r.advance_ms(500);
    CHECK(r.dev.flags() == flag::kBoot);
}

void test_closed_pulse_configurable() {
    g_test = "closed_pulse";
    Config c;
    c.servo_closed_us = 900;
    Rig r(c);
    CHECK(r.hal.servo[0] == 900);
    CHECK(check_config(c) == nullptr);
    c.servo_closed_us = 700;
    CHECK(check_config(c) != nullptr);
    c = Config();
    c.adc_samples = 4;
    CHECK(check_config(c) != nullptr);
    CHECK(check_config(Config()) == nullptr);
}

void test_hello() {
    g_test = "hello";
    Config c;
    c.channels = 3;
    c.hard_limit_counts[1] = 40000;
    c.board_id = 0x1768abcd;
    Rig r(c);
    Message h;
    h.type = MsgType::Hello;
    h.seq = 5;
    Message info = r.ask(h);
    CHECK(info.type == MsgType::Info && info.seq == 5 && info.protocol == 1);
    CHECK(info.firmware[0] == kFirmwareMajor && info.board_id == 0x1768abcd && info.watchdog_ms == 100);
    CHECK(info.channels == 3 && info.servo_min_us == 750 && info.servo_max_us == 2250);
    CHECK(info.hard_limit_counts == 40000);  // the lowest channel's
    h.protocol = 2;
    h.seq = 6;
    CHECK(is_nack(r.ask(h), 6, Nack::Version));
}

void test_arm_command() {
    g_test = "arm_command";
    Config c;
    c.channels = 2;
    Rig r(c);
    Message st = r.simple(MsgType::Arm, 1);
    CHECK(is_state(st, 1) && st.flags == flag::kArmed);
    st = r.command(2, {1500, 2250});
    CHECK(is_state(st, 2) && st.servo_us[0] == 1500 && st.servo_us[1] == 2250);
    CHECK(r.hal.servo[0] == 1500 && r.hal.servo[1] == 2250);
    CHECK(is_nack(r.command(3, {749, 1500}), 3, Nack::Range));
    CHECK(is_nack(r.command(4, {1500, 2251}), 4, Nack::Range));
    CHECK(is_nack(r.command(5, {1500}), 5, Nack::Range));  // channel count
    CHECK(is_nack(r.command(6, {1500, 1500, 1500}), 6, Nack::Range));
    CHECK(r.hal.servo[0] == 1500 && r.hal.servo[1] == 2250);  // refused commands change nothing
    st = r.simple(MsgType::Disarm, 7);
    CHECK(is_state(st, 7) && st.flags == 0 && r.hal.servo[0] == 750 && r.hal.servo[1] == 750);
    // INFO / STATE / NACK sent to the device: valid frames of the wrong direction
    Message wrong;
    wrong.type = MsgType::Nack;
    wrong.seq = 8;
    CHECK(is_nack(r.ask(wrong), 8, Nack::Type));
}

void test_watchdog() {
    g_test = "watchdog";
    Rig r;
    r.simple(MsgType::Arm, 1);
    r.command(2, {2000});
    r.advance_ms(60);
    CHECK(r.dev.armed());
    r.simple(MsgType::Hello, 3);  // any valid frame feeds the watchdog
    r.hal.frames();
    r.advance_ms(99);
    CHECK(r.dev.armed() && r.hal.servo[0] == 2000);
    r.advance_ms(1);
    CHECK(!r.dev.armed() && r.hal.servo[0] == 750);
    CHECK(r.dev.flags() == flag::kWatchdog);
    CHECK(is_nack(r.command(4, {2000}), 4, Nack::NotArmed));
    Message st = r.simple(MsgType::Arm, 5);
    CHECK(is_state(st, 5) && st.flags == flag::kArmed);  // ARM clears WATCHDOG
    // bad frames do not feed it
    r.advance_ms(50);
    const uint8_t noise[] = {0x03, 0x02, 0x02, 0x03, 0x9e, 0xc5, 0x00};  // ARM with a bad CRC
    r.dev.rx(noise, sizeof noise);
    r.advance_ms(50);
    CHECK(!r.dev.armed() && (r.dev.flags() & flag::kWatchdog));
    // a frame after a long silence finds the device disarmed, even without a poll in between
    r.simple(MsgType::Arm, 6);
    r.hal.t += 200000;
    CHECK(is_nack(r.command(7, {2000}), 7, Nack::NotArmed));
}

void test_watchdog_clock_wrap() {
    g_test = "watchdog_wrap";
    Rig r;
    r.hal.t = 0xFFFFFFFFu - 50000u;  // 50 ms before the u32 microsecond clock wraps
    r.dev.poll();
    r.simple(MsgType::Arm, 1);
    r.advance_ms(99);
    CHECK(r.dev.armed());
    r.advance_ms(1);
    CHECK(!r.dev.armed() && (r.dev.flags() & flag::kWatchdog));
}

void test_overpressure_latch() {
    g_test = "overpressure";
    Config c;
    c.channels = 2;
    c.hard_limit_counts[0] = 47000;
    c.hard_limit_counts[1] = 30000;
    Rig r(c);
    r.simple(MsgType::Arm, 1);
    r.command(2, {2250, 2250});
    r.hal.adc[1] = 29999;
    r.advance_ms(2);
    CHECK(r.dev.armed());
    r.hal.adc[1] = 30000;  // per-channel limit
    r.advance_ms(2);
    CHECK(!r.dev.armed() && r.hal.servo[0] == 750 && r.hal.servo[1] == 750);
    CHECK(r.dev.flags() == flag::kOverpressure);
    CHECK(is_nack(r.simple(MsgType::Arm, 3), 3, Nack::Tripped));
    CHECK(is_nack(r.simple(MsgType::ClearFault, 4), 4, Nack::StillHigh));
    r.hal.adc[1] = 20000;
    r.advance_ms(2);
    CHECK(r.dev.flags() == flag::kOverpressure);  // latched below the limit too
    CHECK(is_nack(r.simple(MsgType::Arm, 5), 5, Nack::Tripped));
    Message st = r.simple(MsgType::ClearFault, 6);
    CHECK(is_state(st, 6) && st.flags == 0);
    st = r.simple(MsgType::Arm, 7);
    CHECK(is_state(st, 7) && st.flags == flag::kArmed);
    st = r.simple(MsgType::ClearFault, 8);  // nothing latched: a plain STATE
    CHECK(is_state(st, 8) && st.flags == flag::kArmed);
    // a trip while disarmed latches too
    r.simple(MsgType::Disarm, 9);
    r.hal.adc[0] = 50000;
    r.advance_ms(2);
    CHECK(r.dev.tripped());
}

void test_median() {
    g_test = "median";
    Rig r;
    r.simple(MsgType::Arm, 1);
    r.hal.seq0 = {2000, 65535, 2001, 0, 2002};  // one spike each way in five samples
    r.advance_ms(3);
    CHECK(r.dev.armed() && r.dev.pressure(0) == 2001 && !(r.dev.flags() & flag::kSensorFault));
    r.hal.seq0 = {50000, 50000, 2000, 50000, 2000};  // a real rise: three of five
    r.advance_ms(1);
    CHECK(r.dev.tripped() && r.dev.pressure(0) == 50000);
}

void test_sensor_fault() {
    g_test = "sensor_fault";
    Rig r;
    r.simple(MsgType::Arm, 1);
    r.hal.adc[0] = 0;  // unplugged
    r.advance_ms(2);
    CHECK(!r.dev.armed() && r.dev.flags() == flag::kSensorFault);
    CHECK(is_nack(r.simple(MsgType::Arm, 2), 2, Nack::Tripped));
    r.hal.adc[0] = 2000;
    r.advance_ms(2);
    CHECK(r.dev.flags() == 0 && is_state(r.simple(MsgType::Arm, 3), 3));
}

void test_hw_reset_flag() {
    g_test = "hw_reset";
    Rig r(Config(), true);
    CHECK(r.dev.flags() == (flag::kBoot | flag::kHwReset));
    CHECK(r.simple(MsgType::Arm, 1).flags == (flag::kArmed | flag::kHwReset));
}

void test_bad_frames(const char* path) {
    g_test = "bad_frames";
    Rig r;
    std::ifstream in(path);
    std::string line;
    int bad = 0;
    std::vector<uint8_t> all;
    while (std::getline(in, line)) {
        if (line.empty() || line[0] == '#' || line.find("ERROR") == std::string::npos) continue;
        const size_t a = line.find('|');
        const size_t b = line.find('|', a + 1);
        auto f = from_hex(line.substr(a + 1, b - a - 1));
        all.insert(all.end(), f.begin(), f.end());
        ++bad;
    }
    r.dev.rx(all.data(), all.size());
    auto answers = r.hal.frames();
    CHECK(bad >= 9 && r.dev.rx_errors() == bad);
    if (r.dev.rx_errors() != bad) std::printf("  rx_errors %d of %d\n", r.dev.rx_errors(), bad);
    CHECK(!r.dev.armed() && r.dev.flags() == flag::kBoot);
    // the CRC-intact ones (type, length x2, value x2) are NACKed, the rest get no answer
    int type = 0, length = 0, range = 0;
    for (auto& m : answers) {
        if (is_nack(m, m.seq, Nack::Type)) ++type;
        else if (is_nack(m, m.seq, Nack::Length)) ++length;
        else if (is_nack(m, m.seq, Nack::Range)) ++range;
    }
    CHECK(answers.size() == 5 && type == 1 && length == 2 && range == 2);
    // a run of noise longer than a frame: dropped and counted once, the next frame is answered
    std::vector<uint8_t> noise(200, 0x55);
    noise.push_back(0);
    r.dev.rx(noise.data(), noise.size());
    CHECK(r.dev.rx_errors() == bad + 1);
    Message st = r.simple(MsgType::Disarm, 42);
    CHECK(is_state(st, 42) && st.rx_errors == bad + 1);
    // frames split across rx() calls and back-to-back delimiters
    Message arm;
    arm.type = MsgType::Arm;
    arm.seq = 43;
    uint8_t buf[kMaxFrame];
    const size_t n = encode(arm, buf, sizeof buf);
    const uint8_t zeros[] = {0, 0, 0};
    r.dev.rx(zeros, sizeof zeros);
    r.dev.rx(buf, 2);
    r.dev.rx(buf + 2, n - 2);
    auto f = r.hal.frames();
    CHECK(f.size() == 1 && is_state(f[0], 43) && r.dev.armed() && r.dev.rx_errors() == bad + 1);
}

// Differential mode: replay a script against a 2-channel Device (limits 40000 counts, watchdog 100 ms,
// sampling on every poll) and print one line per step, for tests/test_firmware.py to compare with
// hardware/emulator.py's DeviceLogic. Script lines: "poll T C0 C1" or "rx T HEX..." (one frame).
// Output: "flags=0xNNNN" after a poll, the answer frame in hex (or "-") after an rx.
int run_script(const char* path) {
    std::ifstream in(path);
    if (!in) return 2;
    Config c;
    c.channels = 2;
    c.hard_limit_counts[0] = c.hard_limit_counts[1] = 40000;
    c.sample_period_us = 0;
    FakeHal hal;
    std::string line;
    std::getline(in, line);  // "start T C0 C1": the board at power-up
    std::istringstream first(line);
    std::string word;
    unsigned long t = 0, c0 = 0, c1 = 0;
    first >> word >> t >> c0 >> c1;
    hal.t = static_cast<uint32_t>(t);
    hal.adc[0] = static_cast<uint16_t>(c0);
    hal.adc[1] = static_cast<uint16_t>(c1);
    Device dev(hal, c);
    dev.begin();
    std::printf("flags=0x%04x\n", dev.flags());
    while (std::getline(in, line)) {
        std::istringstream ls(line);
        ls >> word >> t;
        hal.t = static_cast<uint32_t>(t);
        if (word == "poll") {
            ls >> c0 >> c1;
            hal.adc[0] = static_cast<uint16_t>(c0);
            hal.adc[1] = static_cast<uint16_t>(c1);
            dev.poll();
            std::printf("flags=0x%04x\n", dev.flags());
        } else {
            std::string rest;
            std::getline(ls, rest);
            auto bytes = from_hex(rest);
            dev.rx(bytes.data(), bytes.size());
            if (hal.out.empty()) std::printf("-\n");
            for (size_t i = 0; i < hal.out.size(); ++i) std::printf(i ? " %02x" : "%02x", hal.out[i]);
            if (!hal.out.empty()) std::printf("\n");
            hal.out.clear();
        }
    }
    return 0;
}

}  // namespace

int main(int argc, char** argv) {
    if (argc < 2) {
        std::printf("usage: %s protocol_vectors.txt | --vectors-only FILE\n", argv[0]);
        return 2;
    }
    int vfail = 0, vtotal = 0;
    if (std::strcmp(argv[1], "--device-script") == 0) return argc < 3 ? 2 : run_script(argv[2]);
    if (std::strcmp(argv[1], "--vectors-only") == 0) {
        // a generated file in the vector format (tests/test_firmware.py: random and mutated frames)
        if (argc < 3) return 2;
        const int ok = run_vectors(argv[2], &vfail, &vtotal);
        std::printf("vectors: %d passed, %d failed\n", ok, vfail);
        return (vfail == 0 && vtotal > 0) ? 0 : 1;
    }
    const int vok = run_vectors(argv[1], &vfail, &vtotal);
    std::printf("vectors: %d passed, %d failed\n", vok, vfail);
    test_cobs_crc();
    test_boot_safe();
    test_closed_pulse_configurable();
    test_hello();
    test_arm_command();
    test_watchdog();
    test_watchdog_clock_wrap();
    test_overpressure_latch();
    test_median();
    test_sensor_fault();
    test_hw_reset_flag();
    test_bad_frames(argv[1]);
    std::printf("device: %d checks passed, %d failed\n", g_pass, g_fail);
    return (vfail == 0 && vtotal > 0 && g_fail == 0) ? 0 : 1;
}
