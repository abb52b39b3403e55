#include "protocol.h"

#include "cobs.h"
#include "crc16.h"

namespace softpneu {

namespace {

void put16(uint8_t* p, uint16_t v) {
    p[0] = static_cast<uint8_t>(v & 0xFF);
    p[1] = static_cast<uint8_t>(v >> 8);
}
void put32(uint8_t* p, uint32_t v) {
    for (int i = 0; i < 4; ++i) p[i] = static_cast<uint8_t>((v >> (8 * i)) & 0xFF);
}
uint16_t get16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
uint32_t get32(const uint8_t* p) {
    return static_cast<uint32_t>(p[0]) | (static_cast<uint32_t>(p[1]) << 8) | (static_cast<uint32_t>(p[2]) << 16) |
           (static_cast<uint32_t>(p[3]) << 24);
}
bool channels_ok(uint8_t n) { return n >= 1 && n <= kMaxChannels; }

constexpr size_t kInfoBody = 1 + 3 + 4 + 2 + 1 + 2 + 2 + 2;  // 17
constexpr size_t kStateHead = 4 + 2 + 2 + 1;                 // 9

}  // namespace

const char* frame_error_name(FrameError e) {
    switch (e) {
        case FrameError::Ok: return "ok";
        case FrameError::Cobs: return "cobs";
        case FrameError::Crc: return "crc";
        case FrameError::Length: return "length";
        case FrameError::Type: return "type";
        case FrameError::Value: return "value";
        case FrameError::Overflow: return "overflow";
    }
    return "?";
}

size_t encode(const Message& m, uint8_t* out, size_t cap) {
    uint8_t p[kMaxPayload + 2];
    size_t n = 0;
    p[n++] = static_cast<uint8_t>(m.type);
    put16(p + n, m.seq);
    n += 2;
    switch (m.type) {
        case MsgType::Hello:
            p[n++] = m.protocol;
            break;
        case MsgType::Arm:
        case MsgType::Disarm:
        case MsgType::ClearFault:
            break;
        case MsgType::Command:
            if (!channels_ok(m.channels)) return 0;
            p[n++] = m.channels;
            for (uint8_t i = 0; i < m.channels; ++i, n += 2) put16(p + n, m.servo_us[i]);
            break;
        case MsgType::Info:
            p[n++] = m.protocol;
            for (int i = 0; i < 3; ++i) p[n++] = m.firmware[i];
            put32(p + n, m.board_id);
            n += 4;
            put16(p + n, m.watchdog_ms);
            n += 2;
            p[n++] = m.channels;
            put16(p + n, m.servo_min_us);
            n += 2;
            put16(p + n, m.servo_max_us);
            n += 2;
            put16(p + n, m.hard_limit_counts);
            n += 2;
            break;
        case MsgType::State:
            if (!channels_ok(m.channels)) return 0;
            put32(p + n, m.t_us);
            n += 4;
            put16(p + n, m.flags);
            n += 2;
            put16(p + n, m.rx_errors);
            n += 2;
            p[n++] = m.channels;
            for (uint8_t i = 0; i < m.channels; ++i, n += 2) put16(p + n, m.pressure[i]);
            for (uint8_t i = 0; i < m.channels; ++i, n += 2) put16(p + n, m.servo_us[i]);
            break;
        case MsgType::Nack:
            p[n++] = m.reason;
            break;
        default:
            return 0;
    }
    put16(p + n, crc16(p, n));
    n += 2;
    if (cap < 1) return 0;
    const size_t k = cobs_encode(p, n, out, cap - 1);
    if (k == 0) return 0;
    out[k] = 0;
    return k + 1;
}

FrameError decode(const uint8_t* frame, size_t n, Message* m, bool* seq_ok) {
    if (seq_ok) *seq_ok = false;
    *m = Message();
    if (n + 1 > kMaxFrame) return FrameError::Overflow;
    uint8_t raw[kMaxFrame];
    size_t len = 0;
    if (!cobs_decode(frame, n, raw, sizeof raw, &len)) return FrameError::Cobs;
    if (len < 3 + 2) return FrameError::Length;
    const size_t plen = len - 2;
    if (crc16(raw, plen) != get16(raw + plen)) return FrameError::Crc;
    const uint8_t kind = raw[0];
    m->seq = get16(raw + 1);
    if (seq_ok) *seq_ok = true;
    const uint8_t* b = raw + 3;
    const size_t bn = plen - 3;
    switch (kind) {
        case static_cast<uint8_t>(MsgType::Hello):
        case static_cast<uint8_t>(MsgType::Nack):
            m->type = static_cast<MsgType>(kind);
            if (bn != 1) return FrameError::Length;
            if (m->type == MsgType::Hello) m->protocol = b[0];
            else m->reason = b[0];
            return FrameError::Ok;
        case static_cast<uint8_t>(MsgType::Arm):
        case static_cast<uint8_t>(MsgType::Disarm):
        case static_cast<uint8_t>(MsgType::ClearFault):
            m->type = static_cast<MsgType>(kind);
            return bn == 0 ? FrameError::Ok : FrameError::Length;
        case static_cast<uint8_t>(MsgType::Command): {
            m->type = MsgType::Command;
            if (bn == 0) return FrameError::Length;
            const uint8_t c = b[0];
            if (!channels_ok(c)) return FrameError::Value;
            if (bn != 1 + 2u * c) return FrameError::Length;
            m->channels = c;
            for (uint8_t i = 0; i < c; ++i) m->servo_us[i] = get16(b + 1 + 2 * i);
            return FrameError::Ok;
        }
        case static_cast<uint8_t>(MsgType::Info):
            m->type = MsgType::Info;
            if (bn != kInfoBody) return FrameError::Length;
            m->protocol = b[0];
            m->firmware[0] = b[1];
            m->firmware[1] = b[2];
            m->firmware[2] = b[3];
            m->board_id = get32(b + 4);
            m->watchdog_ms = get16(b + 8);
            m->channels = b[10];
            m->servo_min_us = get16(b + 11);
            m->servo_max_us = get16(b + 13);
            m->hard_limit_counts = get16(b + 15);
            return FrameError::Ok;
        case static_cast<uint8_t>(MsgType::State): {
            m->type = MsgType::State;
            if (bn < kStateHead) return FrameError::Length;
            const uint8_t c = b[8];
            if (!channels_ok(c)) return FrameError::Value;
            if (bn != kStateHead + 4u * c) return FrameError::Length;
            m->t_us = get32(b);
            m->flags = get16(b + 4);
            m->rx_errors = get16(b + 6);
            m->channels = c;
            for (uint8_t i = 0; i < c; ++i) {
                m->pressure[i] = get16(b + kStateHead + 2 * i);
                m->servo_us[i] = get16(b + kStateHead + 2 * (c + i));
            }
            return FrameError::Ok;
        }
        default:
            return FrameError::Type;
    }
}

bool FrameReader::push(uint8_t byte) {
    if (byte != 0) {
        if (dropping_) return false;
        if (fill_ + 1 >= kMaxFrame) {  // as Decoder: kMaxFrame bytes without a delimiter is noise
            dropping_ = true;
            fill_ = 0;
            return false;
        }
        buf_[fill_++] = byte;
        return false;
    }
    len_ = fill_;
    fill_ = 0;
    overflowed_ = dropping_;
    dropping_ = false;
    if (overflowed_) {
        len_ = 0;
        return true;
    }
    return len_ > 0;  // back-to-back delimiters carry nothing
}

}  // namespace softpneu
