# Builds the PIC16F877A firmware with gputils' gpasm: `make` (or `make firmware` at the top).
#   build/pam_v2_4mhz.hex    thesis board: XT 4 MHz, 9600 baud     (flash this one)
#   build/pam_v2_20mhz.hex   20 MHz crystal, 115200 baud
#   build/*.cod              symbols for gpsim; build/sim/*: the tests' simulator builds
GPASM ?= gpasm
SOURCES := $(wildcard src/*.asm src/*.inc)
HEX := build/pam_v2_4mhz.hex build/pam_v2_20mhz.hex
SIM := build/sim/pam_v2_4mhz.cod build/sim/pam_v2_20mhz.cod

.PHONY: all sim clean
all: $(HEX)
sim: $(SIM)

build/pam_v2_%mhz.hex: $(SOURCES)
	@command -v $(GPASM) >/dev/null || { echo "error: gpasm not found; run 'make setup' (installs gputils)" >&2; exit 1; }
	@mkdir -p build
	$(GPASM) -q -D CLOCK_MHZ=$* -I src -o $@ src/pam_v2.asm

build/sim/pam_v2_%mhz.cod: $(SOURCES)
	@mkdir -p build/sim
	$(GPASM) -q -D CLOCK_MHZ=$* -D GPSIM_TX_PACE -I src -o build/sim/pam_v2_$*mhz.hex src/pam_v2.asm

clean:
	rm -rf build
