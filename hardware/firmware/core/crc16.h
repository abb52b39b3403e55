// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor
// (Python: binascii.crc_hqx(data, 0xFFFF)).
#pragma once
#include <cstddef>
#include <cstdint>

namespace softpneu {

uint16_t crc16(const uint8_t* data, size_t n, uint16_t crc = 0xFFFF);

}  // namespace softpneu
