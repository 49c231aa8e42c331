# MicroPython user C module `tvude` (make-based ports, e.g. mimxrt for the TEENSY41 board):
#   make -C ports/mimxrt BOARD=TEENSY41 USER_C_MODULES=<codegen out>/usermod
# The generated core sits two folders up (the `tvude codegen` output folder).
TVUDE_MOD_DIR := $(USERMOD_DIR)
TVUDE_CORE_DIR := $(TVUDE_MOD_DIR)/../..

# the module's own sources, one job a file (modtvude.c lists them); all hold qstrs or
# MP_ERROR_TEXT, so all are scanned
SRC_USERMOD_C += $(TVUDE_MOD_DIR)/modtvude.c $(TVUDE_MOD_DIR)/tvude_buffers.c \
    $(TVUDE_MOD_DIR)/tvude_controller.c $(TVUDE_MOD_DIR)/tvude_codec.c \
    $(TVUDE_MOD_DIR)/tvude_route.c $(TVUDE_MOD_DIR)/tvude_stats.c \
    $(TVUDE_MOD_DIR)/tvude_feedback.c
# the core has no qstrs: library sources are not scanned for them
SRC_USERMOD_LIB_C += $(TVUDE_CORE_DIR)/tvude_gen.c $(TVUDE_CORE_DIR)/tvude.c
CFLAGS_USERMOD += -I$(TVUDE_CORE_DIR) -ffp-contract=off
