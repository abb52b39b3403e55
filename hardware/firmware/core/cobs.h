// Consistent Overhead Byte Stuffing, byte for byte as the Python `cobs` package
// (cobs.cobs.encode / decode) that hardware/protocol.py uses.
#pragma once
#include <cstddef>
#include <cstdint>

namespace softpneu {

// Encode n bytes into out (no delimiter). Returns the encoded length, 0 if cap is too small.
size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out, size_t cap);

// Decode n bytes (no delimiter) into out. Returns false on a zero byte in the input, a length code
// that runs past the end, or an output longer than cap; *out_n is the decoded length.
bool cobs_decode(const uint8_t* in, size_t n, uint8_t* out, size_t cap, size_t* out_n);

}  // namespace softpneu
