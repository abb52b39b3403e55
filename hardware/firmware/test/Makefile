# Host unit tests of the firmware core: make -C hardware/firmware/test test
# (tests/test_firmware.py compiles the same sources with the same flags into pytest's tmp_path.)
CXX ?= g++
CXXFLAGS ?= -std=c++17 -O1 -g -Wall -Wextra -Werror -Wshadow
SANITIZE ?= -fsanitize=address,undefined -fno-sanitize-recover=all
BUILD ?= build
CORE := $(wildcard ../core/*.cpp)
HEADERS := $(wildcard ../core/*.h)
VECTORS := ../../protocol_vectors.txt

.PHONY: all test clean
all: $(BUILD)/fwtest

$(BUILD)/fwtest: $(CORE) $(HEADERS) test_main.cpp
	@mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) $(SANITIZE) $(CORE) test_main.cpp -o $@

test: $(BUILD)/fwtest
	$(BUILD)/fwtest $(VECTORS)

clean:
	rm -rf $(BUILD)
