# SPDX-License-Identifier: MIT
# envprobe — build, tests and tools. `make run` and `make check` are the two commands. Every
# target first installs the Debian packages it needs (as root) or says which are missing; where
# they are present, or on a system without dpkg, it only builds (gcc and stb's headers).

BUILD      := build
CC         := gcc
STRICT     := -std=c99 -Wall -Wextra -Werror -pedantic
HOSTFLAGS  := -std=c99 -D_POSIX_C_SOURCE=200809L -Wall -Wextra -Werror
SAN        := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g -O1
# the real maps: the team's in ../shared/hdri, or else the copies in tests/hdri (a fresh clone)
HDRI       ?= $(firstword $(wildcard ../shared/hdri) tests/hdri)
FUZZ_SECONDS ?= 20
ARM_CC     := arm-linux-gnueabihf-gcc
ARM_FLAGS  := -mcpu=cortex-a8 -mfpu=neon -mfloat-abi=hard -O2
QEMU_ARM   := qemu-arm -L /usr/arm-linux-gnueabihf
MCU_CC     := arm-none-eabi-gcc
MCU_FLAGS  := -mcpu=cortex-m3 -mthumb -O2 -DEP_AUTO_NORMALS=128 -DEP_FILTER_MAX_LIGHTS=128 -DEP_LIVE_MAX_SOURCE=32 -DEP_LIVE_FILL_LEVEL=1  # smaller estimate, filters and source memory for 256 KiB of RAM
MCU_LINK   := --specs=nano.specs --specs=rdimon.specs -nostartfiles -T port/mcu/mps2-an385.ld
QEMU_MCU   := qemu-system-arm -M mps2-an385 -nographic -semihosting -kernel

PKGS_RUN   := gcc libc6-dev libstb-dev
PKGS_CHECK := $(PKGS_RUN) clang libclang-rt-14-dev gcc-arm-linux-gnueabihf libc6-dev-armhf-cross \
              qemu-user gcc-arm-none-eabi binutils-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm libchealpix-dev \
              valgrind bsdextrautils curl cmake pkgconf

CORE       := envprobe.c envprobe.h
# three layers under port/: the device (linux: the server, HTTP, V4L2, the pipeline), the
# simulated camera (sim), and the command-line tools (tools), the only one that sees both
DEVICE_SRC := port/linux/serve.c port/linux/config.c port/linux/http.c port/linux/page.c port/linux/v4l2.c port/linux/host.c port/linux/pipeline.c port/linux/track.c
SIM_SRC    := port/sim/scene.c port/sim/camera.c port/sim/scenario.c port/sim/device.c
TOOLS_SRC  := port/tools/main.c port/tools/serve_cmd.c port/tools/merge.c port/tools/multicam.c port/tools/render.c port/tools/capture.c port/tools/eval.c \
              port/tools/stability.c port/tools/v4l2_emu.c
HOST_SRC   := $(TOOLS_SRC) $(DEVICE_SRC) $(SIM_SRC) envprobe.c
HOST_HDR   := envprobe.h port/camera.h $(wildcard port/linux/*.h port/sim/*.h port/tools/*.h)
UNIT_DEPS  := tests/unit.c tests/check.h tests/twin.h tests/capture_stream.h $(CORE) $(BUILD)/gen/probe_data.h
LOGS       := $(BUILD)/logs

.PHONY: n900 bench bench-frame all run check check-rules check-host check-sim check-stb check-healpix check-stress check-maps check-capture check-budget check-stability check-render check-cli check-readme check-integrate check-v4l2 check-serve check-merge check-fuzz check-arm check-mcu \
        size fuzz clean install deps-run deps-check deps-bench

all: $(BUILD)/envprobe

deps-run:
	@sh tests/deps.sh $(PKGS_RUN)
deps-check:
	@sh tests/deps.sh $(PKGS_CHECK)
deps-bench:
	@sh tests/deps.sh $(PKGS_CHECK) python3-opencv python3-numpy

$(BUILD)/envprobe: $(HOST_SRC) $(HOST_HDR) | deps-run
	@mkdir -p $(BUILD)
	@printf '#include <stb/stb_image.h>\n' | $(CC) -E -x c - > /dev/null 2>&1 || { echo "envprobe: stb/stb_image.h not found: install libstb-dev (make run and make check do, as root)" >&2; exit 1; }
	$(CC) $(HOSTFLAGS) -O2 -pthread -o $@ $(HOST_SRC) -lstb -lm

# The main job: the device, with the simulated camera in the built-in room, on LISTEN.
LISTEN ?= 127.0.0.1:8080
run: $(BUILD)/envprobe
	$(BUILD)/envprobe serve --listen $(LISTEN)

# ---- generated test inputs: the embedded probe, and the hashes the ARM builds must match
$(BUILD)/gen/probe.hdr: $(BUILD)/envprobe
	@mkdir -p $(BUILD)/gen
	$(BUILD)/envprobe scene -w 64 -h 32 -o $@
$(BUILD)/gen/probe_data.h: $(BUILD)/gen/probe.hdr tests/bin2c.sh
	sh tests/bin2c.sh $< ep_probe_hdr > $@
$(BUILD)/gen-host/golden.h:
	@mkdir -p $(BUILD)/gen-host
	printf '#define EP_GOLDEN_PIXELS 0u\n#define EP_GOLDEN_LIGHTS 0u\n#define EP_GOLDEN_PROBE 0u\n#define EP_GOLDEN_Q2 0u\n#define EP_GOLDEN_CAPTURE 0u\n' > $@
$(BUILD)/host/unit-plain: $(UNIT_DEPS) $(BUILD)/gen-host/golden.h
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -O2 -DEP_TEST_FLOAT -I$(BUILD)/gen-host -I$(BUILD)/gen tests/unit.c envprobe.c -lm -o $@
$(BUILD)/gen/golden.h: $(BUILD)/host/unit-plain
	$< --golden | grep '^#define' > $@.tmp && mv $@.tmp $@

# ---- test binaries
$(BUILD)/host/unit: $(UNIT_DEPS) $(BUILD)/gen-host/golden.h
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) -DEP_TEST_FLOAT -DEP_SUITE='"unit-host"' -I$(BUILD)/gen-host -I$(BUILD)/gen tests/unit.c envprobe.c -lm -o $@
$(BUILD)/host/stb: tests/stb.c tests/check.h port/sim/scene.c $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) tests/stb.c port/sim/scene.c envprobe.c -lstb -lm -o $@
$(BUILD)/host/healpix: tests/healpix.c tests/check.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) tests/healpix.c envprobe.c -lchealpix -lm -o $@
$(BUILD)/host/stress: tests/stress.c tests/check.h tests/twin.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -O2 -g -fsanitize=undefined -fno-sanitize-recover=all tests/stress.c envprobe.c -lm -o $@
$(BUILD)/host/maps: tests/maps.c tests/check.h tests/twin_q2.h port/tools/eval.c $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -O2 -g -fsanitize=undefined -fno-sanitize-recover=all tests/maps.c port/tools/eval.c envprobe.c -lchealpix -lm -o $@
CAPTURE_SRC := tests/capture.c port/tools/capture.c port/linux/pipeline.c port/linux/track.c port/linux/host.c port/tools/eval.c port/sim/camera.c port/sim/scene.c envprobe.c
$(BUILD)/host/capture: $(CAPTURE_SRC) tests/check.h $(HOST_HDR) $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) $(CAPTURE_SRC) -lstb -lm -o $@
STAB_SRC := tests/stability.c port/tools/stability.c port/linux/track.c port/tools/capture.c port/linux/pipeline.c port/linux/host.c port/tools/eval.c \
            port/sim/scenario.c port/sim/camera.c port/sim/scene.c envprobe.c
$(BUILD)/host/stability: $(STAB_SRC) tests/check.h $(HOST_HDR) $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -O2 -g -fsanitize=undefined -fno-sanitize-recover=all $(STAB_SRC) -lstb -lm -o $@
BUDGET_SRC := tests/budget.c port/linux/track.c port/linux/host.c port/tools/eval.c port/sim/scene.c envprobe.c
$(BUILD)/host/budget: $(BUDGET_SRC) tests/check.h port/linux/track.h port/tools/eval.h port/sim/scene.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -O2 -g -fsanitize=address,undefined -fno-sanitize-recover=all $(BUDGET_SRC) -lm -o $@
$(BUILD)/host/envprobe-san: $(HOST_SRC) $(HOST_HDR) | deps-check
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) -pthread -o $@ $(HOST_SRC) -lstb -lm
# the server's threads (camera, HTTP) under ThreadSanitizer
$(BUILD)/host/envprobe-tsan: $(HOST_SRC) $(HOST_HDR) | deps-check
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -fsanitize=thread -g -O1 -pthread -o $@ $(HOST_SRC) -lstb -lm
V4L2_SRC := tests/v4l2.c port/linux/v4l2.c port/tools/v4l2_emu.c port/tools/capture.c port/linux/pipeline.c port/linux/track.c port/linux/host.c port/tools/eval.c port/sim/camera.c port/sim/scene.c envprobe.c
$(BUILD)/host/v4l2: $(V4L2_SRC) tests/check.h port/linux/v4l2.h port/tools/v4l2_emu.h port/sim/camera.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) $(V4L2_SRC) -lstb -lm -o $@
SIMR_SRC := tests/sim_render.c port/sim/camera.c port/sim/scene.c envprobe.c
$(BUILD)/host/sim_render: $(SIMR_SRC) tests/check.h port/sim/camera.h port/sim/scene.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) -DEP_SUITE='"sim-render"' $(SIMR_SRC) -lm -o $@
$(BUILD)/host/merge: tests/merge.c tests/check.h port/sim/scene.c port/sim/scene.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) -O2 -g -fsanitize=undefined -fno-sanitize-recover=all tests/merge.c port/sim/scene.c envprobe.c -lm -o $@
$(BUILD)/host/frozen_device: tests/frozen_device.c port/linux/http.c port/linux/http.h port/linux/host.c $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) tests/frozen_device.c port/linux/http.c port/linux/host.c envprobe.c -lm -o $@
$(BUILD)/host/serve_check: tests/serve_check.c tests/check.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) tests/serve_check.c envprobe.c -lstb -lm -o $@
$(BUILD)/host/serve_clients: tests/serve_clients.c tests/check.h
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) tests/serve_clients.c -o $@
$(BUILD)/fuzz/fuzz_csv: tests/fuzz_csv.c port/tools/eval.c port/tools/eval.h $(CORE)
	@mkdir -p $(BUILD)/fuzz
	clang -std=c99 -D_POSIX_C_SOURCE=200809L -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all tests/fuzz_csv.c port/tools/eval.c envprobe.c -lm -o $@
$(BUILD)/fuzz/fuzz_config: tests/fuzz_config.c port/linux/config.c port/linux/config.h port/linux/track.c port/linux/host.c $(CORE)
	@mkdir -p $(BUILD)/fuzz
	clang -std=c99 -D_POSIX_C_SOURCE=200809L -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all tests/fuzz_config.c port/linux/config.c port/linux/track.c port/linux/host.c envprobe.c -lm -o $@
$(BUILD)/fuzz/fuzz_times: tests/fuzz_times.c port/linux/host.c port/linux/host.h $(CORE)
	@mkdir -p $(BUILD)/fuzz
	clang -std=c99 -D_POSIX_C_SOURCE=200809L -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all tests/fuzz_times.c port/linux/host.c envprobe.c -lm -o $@
$(BUILD)/fuzz/fuzz_%: tests/fuzz_%.c $(CORE)
	@mkdir -p $(BUILD)/fuzz
	clang -std=c99 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all $< envprobe.c -o $@
$(BUILD)/arm/unit: $(UNIT_DEPS) $(BUILD)/gen/golden.h
	@mkdir -p $(BUILD)/arm
	$(ARM_CC) $(STRICT) $(ARM_FLAGS) -DEP_TEST_FLOAT -DEP_SUITE='"unit-arm"' -I$(BUILD)/gen tests/unit.c envprobe.c -lm -o $@
$(BUILD)/mcu/unit.elf: $(UNIT_DEPS) $(BUILD)/gen/golden.h port/mcu/startup.c port/mcu/mps2-an385.ld
	@mkdir -p $(BUILD)/mcu
	$(MCU_CC) -std=c99 -Wall -Wextra -Werror $(MCU_FLAGS) -DEP_NO_CAPTURE -DEP_SUITE='"unit-mcu"' -I$(BUILD)/gen $(MCU_LINK) \
	    port/mcu/startup.c tests/unit.c envprobe.c -o $@
# the microcontroller pipeline: a simulated 320x240 RGB565 burst embedded in flash, six
# exposures 8x apart in whole microseconds (the built-in scene's sun is 2^20 times its sky)
MCU_TIMES := 0.524288,0.065536,0.008192,0.001024,0.000128,0.000016
$(BUILD)/gen/mcu/lens.txt: $(BUILD)/envprobe tests/mcu-lens.txt Makefile
	@mkdir -p $(BUILD)/gen/mcu $(BUILD)/gen/mcu-yuyv
	@$(BUILD)/envprobe sim --lens tests/mcu-lens.txt --format rgb565 --times $(MCU_TIMES) -o $(BUILD)/gen/mcu > $(BUILD)/gen/mcu-sim.log 2>&1 || { cat $(BUILD)/gen/mcu-sim.log; exit 1; }
	@$(BUILD)/envprobe sim --lens tests/mcu-lens.txt --format yuyv --times $(MCU_TIMES) -o $(BUILD)/gen/mcu-yuyv > $(BUILD)/gen/mcu-sim.log 2>&1 || { cat $(BUILD)/gen/mcu-sim.log; exit 1; }
$(BUILD)/gen/mcu_burst.h: $(BUILD)/gen/mcu/lens.txt tests/bin2c.sh
	{ for k in 0 1 2 3 4 5; do sh tests/bin2c.sh $(BUILD)/gen/mcu/frame$$k.rgb565 mcu_frame$$k; sh tests/bin2c.sh $(BUILD)/gen/mcu-yuyv/frame$$k.yuyv mcu_yuyv$$k; done; \
	  sh tests/bin2c.sh $(BUILD)/gen/mcu/lens.txt mcu_lens; sh tests/bin2c.sh $(BUILD)/gen/mcu/response.txt mcu_response; \
	  echo 'static const unsigned char *const mcu_frames[6] = {mcu_frame0, mcu_frame1, mcu_frame2, mcu_frame3, mcu_frame4, mcu_frame5};'; \
	  echo 'static const unsigned char *const mcu_yuyv[6] = {mcu_yuyv0, mcu_yuyv1, mcu_yuyv2, mcu_yuyv3, mcu_yuyv4, mcu_yuyv5};'; \
	  echo 'static const uint32_t mcu_times_us[6] = {524288, 65536, 8192, 1024, 128, 16};'; } > $@.tmp && mv $@.tmp $@
MCU_PIPE := tests/mcu_pipeline.c port/mcu/camera.c envprobe.c
$(BUILD)/mcu/pipeline.elf: $(MCU_PIPE) port/mcu/camera.h tests/check.h $(BUILD)/gen/mcu_burst.h port/mcu/startup.c port/mcu/mps2-an385.ld $(CORE)
	@mkdir -p $(BUILD)/mcu
	$(MCU_CC) -std=c99 -Wall -Wextra -Werror $(MCU_FLAGS) -I$(BUILD)/gen $(MCU_LINK) port/mcu/startup.c $(MCU_PIPE) -o $@
$(BUILD)/host/mcu_pipeline: $(MCU_PIPE) port/mcu/camera.h tests/check.h $(BUILD)/gen/mcu_burst.h $(CORE)
	@mkdir -p $(BUILD)/host
	$(CC) $(HOSTFLAGS) $(SAN) -DEP_AUTO_NORMALS=128 -DEP_FILTER_MAX_LIGHTS=128 -DEP_LIVE_MAX_SOURCE=32 -DEP_LIVE_FILL_LEVEL=1 -I$(BUILD)/gen $(MCU_PIPE) -o $@
$(BUILD)/mcu/capture.elf: tests/mcu_capture.c tests/capture_stream.h tests/check.h $(CORE) $(BUILD)/gen/golden.h port/mcu/startup.c port/mcu/mps2-an385.ld
	@mkdir -p $(BUILD)/mcu
	$(MCU_CC) -std=c99 -Wall -Wextra -Werror $(MCU_FLAGS) -I$(BUILD)/gen $(MCU_LINK) port/mcu/startup.c tests/mcu_capture.c envprobe.c -o $@

# ---- the suites; each leaves a log whose last line is "suite: N passed, N failed"
check-rules: | deps-check
	@mkdir -p $(LOGS)
	@sh tests/rules.sh $(BUILD)/rules > $(LOGS)/rules.log 2>&1; s=$$?; cat $(LOGS)/rules.log; exit $$s
check-host: $(BUILD)/host/unit | deps-check
	@mkdir -p $(LOGS)
	@$< > $(LOGS)/unit-host.log 2>&1; s=$$?; cat $(LOGS)/unit-host.log; exit $$s
check-sim: $(BUILD)/host/sim_render | deps-check
	@mkdir -p $(LOGS)
	@$< > $(LOGS)/sim-render.log 2>&1; s=$$?; cat $(LOGS)/sim-render.log; exit $$s
check-stb: $(BUILD)/host/stb | deps-check
	@mkdir -p $(LOGS)
	@$< $(HDRI) > $(LOGS)/stb.log 2>&1; s=$$?; cat $(LOGS)/stb.log; exit $$s
check-healpix: $(BUILD)/host/healpix | deps-check
	@mkdir -p $(LOGS)
	@$< > $(LOGS)/healpix.log 2>&1; s=$$?; cat $(LOGS)/healpix.log; exit $$s
check-stress: $(BUILD)/host/stress
	@mkdir -p $(LOGS)
	@$< > $(LOGS)/stress.log 2>&1; s=$$?; cat $(LOGS)/stress.log; exit $$s
check-capture: $(BUILD)/host/capture | deps-check
	@mkdir -p $(LOGS)
	@echo "capture: the simulated camera, fusion at remap and the targets on the maps in $(HDRI) (about 5 s a map)"
	@$< $(HDRI) > $(LOGS)/capture.log 2>&1; s=$$?; cat $(LOGS)/capture.log; exit $$s
check-maps: $(BUILD)/host/maps
	@mkdir -p $(LOGS)
	@echo "maps: Pharr, the Q2-Tree, its twin, live and automatic counts on the maps in $(HDRI) (about 10 s a map)"
	@$< $(HDRI) > $(LOGS)/maps.log 2>&1; s=$$?; cat $(LOGS)/maps.log; exit $$s
check-budget: $(BUILD)/host/budget | deps-check
	@mkdir -p $(LOGS)
	@echo "budget: -n is a cap: every method and count on random maps of discs and the four-disc scene (about 1 min)"
	@$< > $(LOGS)/budget.log 2>&1; s=$$?; cat $(LOGS)/budget.log; exit $$s
check-stability: $(BUILD)/host/stability | deps-check
	@mkdir -p $(LOGS)
	@echo "stability: the six scenarios, every method, on the built-in scene (through the camera too, about 5 min) and the maps in $(HDRI) (about 15 s a map)"
	@$< $(HDRI) > $(LOGS)/stability.log 2>&1; s=$$?; cat $(LOGS)/stability.log; exit $$s
# each parser's fuzzer for FUZZ_SECONDS from its seed corpus tests/corpus/NAME
FUZZERS := hdr q2 calib http lights resp csv config times
FUZZ_DICT = $$([ -f tests/$$t.dict ] && echo -dict=tests/$$t.dict)
check-render: $(BUILD)/envprobe | deps-check
	@mkdir -p $(LOGS)
	@sh tests/render.sh $(BUILD)/envprobe $(BUILD)/render > $(LOGS)/render.log 2>&1; s=$$?; cat $(LOGS)/render.log; exit $$s
# the command line's refusals, table-driven, under ASan and UBSan
check-cli: $(BUILD)/host/envprobe-san | deps-check
	@mkdir -p $(LOGS)
	@sh tests/cli.sh $(BUILD)/host/envprobe-san $(BUILD)/cli > $(LOGS)/cli.log 2>&1; s=$$?; cat $(LOGS)/cli.log; exit $$s
check-readme: $(BUILD)/envprobe | deps-check
	@mkdir -p $(LOGS)
	@sh tests/readme.sh $(BUILD)/envprobe $(BUILD)/readme > $(LOGS)/readme.log 2>&1; s=$$?; cat $(LOGS)/readme.log; exit $$s
check-v4l2: $(BUILD)/host/v4l2 | deps-check
	@mkdir -p $(LOGS)
	@$(BUILD)/host/v4l2 > $(LOGS)/v4l2.log 2>&1; s=$$?; cat $(LOGS)/v4l2.log; exit $$s
check-serve: $(BUILD)/host/envprobe-san $(BUILD)/host/envprobe-tsan $(BUILD)/host/serve_check $(BUILD)/host/serve_clients | deps-check
	@mkdir -p $(LOGS)
	@sh tests/serve.sh $(BUILD)/host/envprobe-san $(BUILD)/host/serve_check $(BUILD)/host/serve_clients $(BUILD)/serve > $(LOGS)/serve.log 2>&1; s=$$?; cat $(LOGS)/serve.log; \
	  echo "serve-tsan: the same suite, the server under ThreadSanitizer (about a minute)"; \
	  SUITE=serve-tsan TSAN_OPTIONS=halt_on_error=0 sh tests/serve.sh $(BUILD)/host/envprobe-tsan $(BUILD)/host/serve_check $(BUILD)/host/serve_clients $(BUILD)/serve-tsan > $(LOGS)/serve-tsan.log 2>&1; t=$$?; \
	  cat $(LOGS)/serve-tsan.log; [ $$s = 0 ] && [ $$t = 0 ]
check-merge: $(BUILD)/envprobe $(BUILD)/host/envprobe-san $(BUILD)/host/merge $(BUILD)/host/frozen_device | deps-check
	@mkdir -p $(LOGS)
	@echo "merge: Algorithm 2 and the PDF merge on the maps in $(HDRI), the four-corner scenario on each, the client, and four devices with one killed (about 2 min)"
	@sh tests/merge.sh $(BUILD)/envprobe $(BUILD)/host/envprobe-san $(BUILD)/host/merge $(BUILD)/host/frozen_device $(BUILD)/merge $(HDRI) > $(LOGS)/merge.log 2>&1; s=$$?; cat $(LOGS)/merge.log; exit $$s
check-fuzz: $(FUZZERS:%=$(BUILD)/fuzz/fuzz_%) | deps-check
	@mkdir -p $(LOGS)
	@rm -f $(LOGS)/fuzz.log; fails=0; for t in $(FUZZERS); do \
	  mkdir -p $(BUILD)/fuzz/corpus-$$t; \
	  echo "fuzz: $(FUZZ_SECONDS) s of libFuzzer on the $$t parser"; \
	  $(BUILD)/fuzz/fuzz_$$t -max_total_time=$(FUZZ_SECONDS) -print_final_stats=0 $(FUZZ_DICT) $(BUILD)/fuzz/corpus-$$t tests/corpus/$$t > $(LOGS)/fuzz-$$t.log 2>&1 \
	    && echo "  fuzz $$t: $$(grep -c '' $(LOGS)/fuzz-$$t.log) log lines, no crash" \
	    || { fails=$$((fails + 1)); tail -n 20 $(LOGS)/fuzz-$$t.log; echo "  fuzz $$t: CRASH (input saved in the working directory)"; }; \
	done; echo "fuzz: $$(($(words $(FUZZERS)) - fails)) passed, $$fails failed" | tee $(LOGS)/fuzz.log; [ $$fails -eq 0 ]
# the N900-class build: the unit tests, the V4L2 port on the emulated device, and the server
# with real clients (on a smaller simulated sensor and probe: qemu-arm runs the simulator slowly)
check-arm: $(BUILD)/arm/unit $(BUILD)/arm/v4l2 $(BUILD)/arm/envprobe $(BUILD)/host/serve_check $(BUILD)/host/serve_clients | deps-check
	@mkdir -p $(LOGS)
	@$(QEMU_ARM) $(BUILD)/arm/unit > $(LOGS)/unit-arm.log 2>&1; s=$$?; cat $(LOGS)/unit-arm.log; \
	 $(QEMU_ARM) $(BUILD)/arm/v4l2 > $(LOGS)/v4l2-arm.log 2>&1; t=$$?; sed 's/^v4l2:/v4l2-arm:/' $(LOGS)/v4l2-arm.log > $(LOGS)/v4l2-arm.tmp; mv $(LOGS)/v4l2-arm.tmp $(LOGS)/v4l2-arm.log; cat $(LOGS)/v4l2-arm.log; \
	 SERVE_ARGS="--sensor 160x120 --probe 180x45" sh tests/serve.sh "$(QEMU_ARM) $(BUILD)/arm/envprobe" $(BUILD)/host/serve_check $(BUILD)/host/serve_clients $(BUILD)/serve-arm \
	   > $(LOGS)/serve-arm.log 2>&1; u=$$?; sed -i 's/^serve:/serve-arm:/' $(LOGS)/serve-arm.log; cat $(LOGS)/serve-arm.log; [ $$s -eq 0 ] && [ $$t -eq 0 ] && [ $$u -eq 0 ]
ARM_HOST_SRC := $(HOST_SRC) tests/stb_impl.c
$(BUILD)/arm/envprobe: $(ARM_HOST_SRC) $(HOST_HDR) | deps-check
	@mkdir -p $(BUILD)/arm
	$(ARM_CC) $(HOSTFLAGS) $(ARM_FLAGS) -pthread -o $@ $(ARM_HOST_SRC) -lm
# a static binary to copy onto the N900 (or any armhf Linux) by itself
$(BUILD)/arm/envprobe-static: $(ARM_HOST_SRC) $(HOST_HDR) | deps-check
	@mkdir -p $(BUILD)/arm
	$(ARM_CC) $(HOSTFLAGS) $(ARM_FLAGS) -static -pthread -o $@ $(ARM_HOST_SRC) -lm
$(BUILD)/arm/v4l2: $(V4L2_SRC) tests/stb_impl.c tests/check.h port/linux/v4l2.h port/tools/v4l2_emu.h $(CORE) | deps-check
	@mkdir -p $(BUILD)/arm
	$(ARM_CC) $(HOSTFLAGS) $(ARM_FLAGS) $(V4L2_SRC) tests/stb_impl.c -lm -o $@
n900: $(BUILD)/arm/envprobe-static
check-mcu: $(BUILD)/mcu/unit.elf $(BUILD)/mcu/capture.elf $(BUILD)/mcu/pipeline.elf $(BUILD)/host/mcu_pipeline | deps-check
	@mkdir -p $(LOGS)
	@arm-none-eabi-size $(BUILD)/mcu/unit.elf $(BUILD)/mcu/capture.elf $(BUILD)/mcu/pipeline.elf
	@$(MCU_CC) $(STRICT) -mcpu=cortex-m4 -mthumb -O2 -c port/mcu/template/board.c -o $(BUILD)/mcu/template-board.o && echo "the template board port compiles for Cortex-M4 (-pedantic -Werror)"
	@$(BUILD)/host/mcu_pipeline > $(LOGS)/pipeline-host.out 2>&1; \
	 timeout 600 $(QEMU_MCU) $(BUILD)/mcu/pipeline.elf > $(LOGS)/pipeline-mcu.out 2>&1; \
	 { cat $(LOGS)/pipeline-mcu.out; \
	   grep -v '^  RAM:' $(LOGS)/pipeline-host.out > $(LOGS)/pipeline-host.cmp; grep -v '^  RAM:' $(LOGS)/pipeline-mcu.out > $(LOGS)/pipeline-mcu.cmp; \
	   if cmp -s $(LOGS)/pipeline-host.cmp $(LOGS)/pipeline-mcu.cmp; then echo "ok   the Cortex-M3's output is the host's, byte for byte ($$(wc -c < $(LOGS)/pipeline-mcu.cmp) bytes; the RAM line aside, as pointers differ)"; p=1; f=0; \
	   else echo "FAIL the Cortex-M3's output differs from the host's:"; diff $(LOGS)/pipeline-host.cmp $(LOGS)/pipeline-mcu.cmp | head -n 20; p=0; f=1; fi; \
	   n=$$(sed -n 's/^mcu-pipeline: \([0-9]*\) passed, 0 failed$$/\1/p' $(LOGS)/pipeline-mcu.out); \
	   if [ -n "$$n" ]; then p=$$((p + n)); else f=$$((f + 1)); fi; \
	   echo "mcu-pipeline: $$p passed, $$f failed"; } > $(LOGS)/mcu-pipeline.log; cat $(LOGS)/mcu-pipeline.log
	@timeout 600 $(QEMU_MCU) $(BUILD)/mcu/unit.elf > $(LOGS)/unit-mcu.log 2>&1; s=$$?; cat $(LOGS)/unit-mcu.log; \
	 timeout 600 $(QEMU_MCU) $(BUILD)/mcu/capture.elf > $(LOGS)/capture-mcu.log 2>&1; t=$$?; cat $(LOGS)/capture-mcu.log; [ $$s -eq 0 ] && [ $$t -eq 0 ]

check: deps-check
	@rm -rf $(LOGS)
	@$(MAKE) --no-print-directory -k check-rules check-host check-sim check-stb check-healpix check-stress check-maps check-capture check-budget check-stability check-render check-cli check-readme check-integrate check-v4l2 check-serve check-merge check-fuzz check-arm check-mcu || true
	@echo "---- summary"
	@sh tests/summary.sh $(LOGS)/rules.log $(LOGS)/unit-host.log $(LOGS)/sim-render.log $(LOGS)/stb.log $(LOGS)/healpix.log $(LOGS)/stress.log $(LOGS)/maps.log $(LOGS)/capture.log \
	    $(LOGS)/budget.log $(LOGS)/stability.log $(LOGS)/render.log $(LOGS)/cli.log $(LOGS)/readme.log $(LOGS)/integrate.log $(LOGS)/v4l2.log $(LOGS)/serve.log $(LOGS)/serve-tsan.log $(LOGS)/merge.log $(LOGS)/fuzz.log $(LOGS)/unit-arm.log $(LOGS)/v4l2-arm.log $(LOGS)/serve-arm.log $(LOGS)/unit-mcu.log $(LOGS)/capture-mcu.log $(LOGS)/mcu-pipeline.log

# Speed: instruction counts (callgrind) and host timings; BENCH_MAP picks the map
BENCH_MAP ?= $(firstword $(wildcard $(HDRI)/studio.hdr) $(BUILD)/gen/scene512.hdr)
$(BUILD)/gen/scene512.hdr: $(BUILD)/envprobe
	@mkdir -p $(BUILD)/gen
	$(BUILD)/envprobe scene -w 512 -h 256 -o $@
$(BUILD)/tools/bench: tests/bench.c $(CORE)
	@mkdir -p $(BUILD)/tools
	$(CC) $(HOSTFLAGS) -O2 -g tests/bench.c envprobe.c -o $@
$(BUILD)/tools/bench_capture: tests/bench_capture.c port/sim/camera.c port/sim/scene.c port/sim/camera.h $(CORE)
	@mkdir -p $(BUILD)/tools
	$(CC) $(HOSTFLAGS) -O2 -g tests/bench_capture.c port/sim/camera.c port/sim/scene.c envprobe.c -lm -o $@
FRAME_SRC := tests/bench_frame.c port/linux/pipeline.c port/linux/track.c port/tools/capture.c port/linux/host.c port/sim/camera.c port/sim/scene.c envprobe.c
$(BUILD)/tools/bench_frame: $(FRAME_SRC) port/linux/pipeline.h port/linux/track.h port/sim/camera.h $(CORE)
	@mkdir -p $(BUILD)/tools
	$(CC) $(HOSTFLAGS) -O2 -g $(FRAME_SRC) -lstb -lm -o $@
$(BUILD)/tools/bench_chart: tests/bench_chart.c tests/peers.h port/tools/eval.c port/tools/eval.h $(CORE)
	@mkdir -p $(BUILD)/tools
	$(CC) $(HOSTFLAGS) -O2 -g tests/bench_chart.c port/tools/eval.c envprobe.c -lm -o $@
$(BUILD)/tools/bench_healpix: tests/bench_healpix.c $(CORE)
	@mkdir -p $(BUILD)/tools
	$(CC) $(HOSTFLAGS) -O2 -g tests/bench_healpix.c envprobe.c -lchealpix -lm -o $@
# the chart runs on every shared map, or on the built-in scene where there are none
CHART_MAPS = $(or $(wildcard $(HDRI)/*.hdr),$(BUILD)/gen/scene512.hdr)
bench: $(BUILD)/tools/bench_frame $(BUILD)/tools/bench $(BUILD)/tools/bench_capture $(BUILD)/tools/bench_chart $(BUILD)/tools/bench_healpix $(BUILD)/envprobe $(BUILD)/gen/scene512.hdr | deps-bench
	@[ -d $(BUILD)/bench ] || rm -f $(BUILD)/bench; mkdir -p $(BUILD)/bench
	@sh tests/bench_frame.sh $(BUILD)/tools/bench_frame $(BUILD)/envprobe $(BUILD)/bench
	@echo "bench: speed against accuracy, every method and light count on $(words $(CHART_MAPS)) map(s) (about 10 s a map)"
	@$(BUILD)/tools/bench_chart $(BUILD)/bench $(CHART_MAPS)
	@echo "bench: HEALPix against libchealpix on the same directions, in one run:"
	@$(BUILD)/tools/bench_healpix | tee $(BUILD)/bench/healpix.csv | column -t -s,
	@sh tests/bench.sh $(BUILD)/tools/bench $(BENCH_MAP) $(BUILD)/bench
	@sh tests/bench_capture.sh $(BUILD)/tools/bench_capture $(BUILD)/envprobe $(BUILD)/bench $(wildcard $(HDRI)/city.hdr)
	@sh tests/previews.sh $(BUILD)/envprobe $(BENCH_MAP) $(BUILD)/bench/previews

# The device frame alone (the first table of make bench)
bench-frame: $(BUILD)/tools/bench_frame $(BUILD)/envprobe | deps-bench
	@mkdir -p $(BUILD)/bench
	@sh tests/bench_frame.sh $(BUILD)/tools/bench_frame $(BUILD)/envprobe $(BUILD)/bench

# A longer fuzzing session: make fuzz FUZZ_SECONDS=600
fuzz: $(FUZZERS:%=$(BUILD)/fuzz/fuzz_%)
	@for t in $(FUZZERS); do mkdir -p $(BUILD)/fuzz/corpus-$$t; \
	  $(BUILD)/fuzz/fuzz_$$t -max_total_time=$(FUZZ_SECONDS) $(FUZZ_DICT) $(BUILD)/fuzz/corpus-$$t tests/corpus/$$t || exit 1; done

# text/data/bss of the core for Cortex-M3 and Cortex-A8, and the RAM of the static contexts
size: | deps-check
	@mkdir -p $(BUILD)/size
	@$(MCU_CC) $(STRICT) -mcpu=cortex-m3 -mthumb -Os -c envprobe.c -o $(BUILD)/size/core-m3.o
	@$(ARM_CC) $(STRICT) $(ARM_FLAGS) -c envprobe.c -o $(BUILD)/size/core-a8.o
	@$(MCU_CC) $(STRICT) -mcpu=cortex-m3 -mthumb -Os -c tests/size_ctx.c -o $(BUILD)/size/ctx-m3.o
	@$(CC) $(STRICT) tests/size_words.c envprobe.c -o $(BUILD)/size/words
	@$(ARM_CC) $(STRICT) $(ARM_FLAGS) -DEP_SIZE_CONFIG=2 -DTABLE_WORDS=$$($(BUILD)/size/words) -c tests/size_ctx.c -o $(BUILD)/size/ctx-n900.o
	@$(MCU_CC) $(STRICT) -mcpu=cortex-m3 -mthumb -Os -DEP_SIZE_CONFIG=3 -c tests/size_ctx.c -o $(BUILD)/size/ctx-mcu-capture.o
	@echo "core (envprobe.c), Cortex-M3 -Os:"; arm-none-eabi-size $(BUILD)/size/core-m3.o | tail -n 1
	@echo "core (envprobe.c), Cortex-A8 -O2:"; arm-linux-gnueabihf-size $(BUILD)/size/core-a8.o | tail -n 1
	@echo "default static context (360x90 probe + Pharr CDFs + 256 lights), bss bytes on Cortex-M3:"
	@arm-none-eabi-size $(BUILD)/size/ctx-m3.o | tail -n 1
	@echo "N900 capture (640x480 UYVY bursts fused whole into 360x90 by area, flags, motion rejection; frames in the V4L2 buffers), bss on Cortex-A8:"
	@arm-linux-gnueabihf-size $(BUILD)/size/ctx-n900.o | tail -n 1
	@echo "microcontroller capture (320x240 RGB565 lines into 180x45), bss on Cortex-M3 (the target: 160 KiB = 163840):"
	@arm-none-eabi-size $(BUILD)/size/ctx-mcu-capture.o | tail -n 1
	@$(MAKE) --no-print-directory $(BUILD)/mcu/pipeline.elf > /dev/null
	@echo "the whole microcontroller pipeline (tests/mcu_pipeline.c: 320x240 RGB565 lines, a 160x40 probe, HEALPix nside 8, 24 lights,"
	@echo "the HTTP responder) on Cortex-M3: flash is text + data (921,600 bytes of it the six embedded test frames), RAM data + bss (the target 163840):"
	@arm-none-eabi-size $(BUILD)/mcu/pipeline.elf | awk 'NR == 1 {print "  flash    RAM"} NR == 2 {print "  " $$1 + $$2 "  " $$2 + $$3}'

# ---- the core as a library: make install PREFIX=... puts envprobe.h, libenvprobe.a and a
# pkg-config file there (port/cmake has the same for CMake: add_subdirectory or install)
PREFIX  ?= /usr/local
VERSION := $(shell awk '/^\#define EP_VERSION_(MAJOR|MINOR|PATCH) / {printf "%s%s", s, $$3; s="."}' envprobe.h)
$(BUILD)/lib/libenvprobe.a: $(CORE)
	@mkdir -p $(BUILD)/lib
	$(CC) $(STRICT) -O2 -c envprobe.c -o $(BUILD)/lib/envprobe.o
	ar rcs $@ $(BUILD)/lib/envprobe.o
install: $(BUILD)/lib/libenvprobe.a
	install -d $(DESTDIR)$(PREFIX)/include $(DESTDIR)$(PREFIX)/lib/pkgconfig
	install -m 644 envprobe.h $(DESTDIR)$(PREFIX)/include/
	install -m 644 $(BUILD)/lib/libenvprobe.a $(DESTDIR)$(PREFIX)/lib/
	sed -e 's|@CMAKE_INSTALL_PREFIX@|$(PREFIX)|' -e 's|@CMAKE_INSTALL_LIBDIR@|lib|' -e 's|@CMAKE_INSTALL_INCLUDEDIR@|include|' \
	    -e 's|@PROJECT_VERSION@|$(VERSION)|' port/cmake/envprobe.pc.in > $(DESTDIR)$(PREFIX)/lib/pkgconfig/envprobe.pc
check-integrate: | deps-check
	@mkdir -p $(LOGS)
	@sh tests/integrate.sh $(BUILD)/integrate > $(LOGS)/integrate.log 2>&1; s=$$?; cat $(LOGS)/integrate.log; exit $$s

clean:
	rm -rf $(BUILD)
