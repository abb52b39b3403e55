# Host unit tests of the firmware core: make -C hardware/firmware/test test
# (tests/test_firmware.py compiles the same sources with the same flags into pytest's tmp_path.)
CXX ?= g++
CXXFLAGS ?= -std=c++17 -O1 -g -Wall -Wextra -Werror -Wshadow
SANITIZE ?= -fsanitize=address,undefined -fno-sanitize-recover=all
BUILD ?= build
CORE := $(wildcard ../core/*.cpp)
HEADERS := $(wildcard ../core/*.h)
VECTORS := ../../protocol_vectors.txt

.PHONY: all test clean cross
all: $(BUILD)/fwtest

$(BUILD)/fwtest: $(CORE) $(HEADERS) test_main.cpp
	@mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) $(SANITIZE) $(CORE) test_main.cpp -o $@

test: $(BUILD)/fwtest
	$(BUILD)/fwtest $(VECTORS)

# The core for the board's Cortex-M3 (Debian: apt-get install gcc-arm-none-eabi libstdc++-arm-none-eabi-newlib):
# no exceptions, no RTTI, no heap; arm-none-eabi-nm -u lists memcpy and memset as its only outside needs.
cross:
	@mkdir -p $(BUILD)/arm
	for f in $(CORE); do arm-none-eabi-g++ -std=c++17 -mcpu=cortex-m3 -mthumb -Os -fno-exceptions -fno-rtti \
	  -Wall -Wextra -Werror -Wconversion -c $$f -o $(BUILD)/arm/$$(basename $$f .cpp).o || exit 1; done
	arm-none-eabi-size $(BUILD)/arm/*.o

clean:
	rm -rf $(BUILD)
