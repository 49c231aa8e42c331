# MicroPython user C module `tvmav`: the MAVLink framing (CRC, SHA-256 signing, conversions).
TVMAV_MOD_DIR := $(USERMOD_DIR)
SRC_USERMOD_C += $(TVMAV_MOD_DIR)/modtvmav.c
