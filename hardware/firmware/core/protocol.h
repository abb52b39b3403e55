// The wire protocol of hardware/protocol.py (the contract), for the firmware and its host tests.
//
// Frame: COBS(payload + crc16_le(payload)) + 0x00, payload = type u8 | seq u16 | body, all
// integers little-endian. See hardware/protocol.py for the message table; hardware/protocol_vectors.txt
// holds the encoded frames both ends are tested against.
#pragma once
#include <cstddef>
#include <cstdint>

namespace softpneu {

constexpr uint8_t kProtocolVersion = 1;
constexpr uint8_t kMaxChannels = 4;
constexpr size_t kMaxFrame = 64;  // longest encoded frame, delimiter included
constexpr size_t kMaxPayload = 3 + 9 + 4 * kMaxChannels;  // the largest: STATE with 4 channels

enum class MsgType : uint8_t {
    Hello = 0x01,
    Arm = 0x02,
    Disarm = 0x03,
    Command = 0x04,
    ClearFault = 0x05,
    Info = 0x81,
    State = 0x84,
    Nack = 0x8F,
};

namespace flag {
constexpr uint16_t kArmed = 0x01;
constexpr uint16_t kWatchdog = 0x02;
constexpr uint16_t kOverpressure = 0x04;
constexpr uint16_t kBoot = 0x08;
constexpr uint16_t kHwReset = 0x10;
constexpr uint16_t kSensorFault = 0x20;
}  // namespace flag

enum class Nack : uint8_t {
    Version = 1,
    NotArmed = 2,
    Tripped = 3,
    Length = 4,
    Type = 5,
    Range = 6,
    StillHigh = 7,
};

// Why a frame was rejected (the reasons of protocol.FrameError).
enum class FrameError : uint8_t { Ok = 0, Cobs, Crc, Length, Type, Value, Overflow };
const char* frame_error_name(FrameError e);

struct Message {
    MsgType type = MsgType::Hello;
    uint16_t seq = 0;
    // HELLO, INFO
    uint8_t protocol = kProtocolVersion;
    // INFO
    uint8_t firmware[3] = {0, 0, 0};
    uint32_t board_id = 0;
    uint16_t watchdog_ms = 0;
    uint16_t servo_min_us = 0;
    uint16_t servo_max_us = 0;
    uint16_t hard_limit_counts = 0;
    // COMMAND, INFO, STATE: channel count
    uint8_t channels = 0;
    // COMMAND, STATE
    uint16_t servo_us[kMaxChannels] = {0, 0, 0, 0};
    // STATE
    uint32_t t_us = 0;
    uint16_t flags = 0;
    uint16_t rx_errors = 0;
    uint16_t pressure[kMaxChannels] = {0, 0, 0, 0};
    // NACK
    uint8_t reason = 0;
};

// Encode msg as a frame (delimiter included) into out; returns its length, 0 if it does not fit
// or the message is invalid (channel count outside 1..kMaxChannels).
size_t encode(const Message& msg, uint8_t* out, size_t cap);

// Decode one frame without its delimiter. On Ok, *msg holds the message. On Type, Length or Value
// the CRC was intact, and *seq_ok is true with msg->seq / msg->type set (the device can NACK it).
FrameError decode(const uint8_t* frame, size_t n, Message* msg, bool* seq_ok = nullptr);

// Splits a byte stream at the 0x00 delimiters (no heap: a fixed kMaxFrame buffer).
// push() returns true when a frame is complete: then frame()/size() hold it, or overflowed() is
// true for a run of bytes longer than a frame (to be counted as an error and dropped).
class FrameReader {
public:
    bool push(uint8_t byte);
    const uint8_t* frame() const { return buf_; }
    size_t size() const { return len_; }
    bool overflowed() const { return overflowed_; }

private:
    uint8_t buf_[kMaxFrame] = {};
    size_t len_ = 0;
    size_t fill_ = 0;
    bool dropping_ = false;
    bool overflowed_ = false;
};

}  // namespace softpneu
