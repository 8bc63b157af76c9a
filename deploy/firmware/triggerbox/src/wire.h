/* Framing of docs/triggerbox-protocol.md: COBS, CRC-16/CCITT-FALSE, a four-byte header. */
#ifndef TRIGGERBOX_WIRE_H
#define TRIGGERBOX_WIRE_H

#include <stdint.h>

#define PROTOCOL_VERSION 1
#define HEADER_SIZE 4
#define MAX_PAYLOAD 48
#define MAX_FRAME (HEADER_SIZE + MAX_PAYLOAD + 2)
#define MAX_ENCODED (MAX_FRAME + MAX_FRAME / 254 + 1)

enum message_type {
	MSG_IDENTIFY = 0x01,
	MSG_SET_RATE = 0x02,
	MSG_ARM = 0x03,
	MSG_START = 0x04,
	MSG_STOP = 0x05,
	MSG_STATUS = 0x06,
	MSG_WATCHDOG = 0x07,
	MSG_HEARTBEAT = 0x08,
	MSG_SYNC_CODE = 0x09,
	MSG_ACK = 0x80,
	MSG_NAK = 0x81,
	MSG_EVENT_BOOT = 0xC0,
	MSG_EVENT_INPUT = 0xC1,
	MSG_EVENT_BURST_COMPLETE = 0xC2,
	MSG_EVENT_WATCHDOG = 0xC3,
};

enum error_code {
	ERR_BAD_LENGTH = 1,
	ERR_UNKNOWN_TYPE = 2,
	ERR_BAD_STATE = 3,
	ERR_OUT_OF_RANGE = 4,
	ERR_BAD_VERSION = 5,
};

struct frame {
	uint8_t version;
	uint8_t type;
	uint8_t seq;
	uint8_t length;
	uint8_t payload[MAX_PAYLOAD];
};

/* Decodes one COBS frame (delimiter excluded) in place; 0 when it is valid. */
int8_t frame_decode(uint8_t *encoded, uint8_t length, struct frame *out);

/* Sends a frame over the UART: COBS(header | payload | crc) then 0x00. */
void frame_send(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t length);

/* Little-endian field helpers. */
void put_u16(uint8_t *at, uint16_t value);
void put_u32(uint8_t *at, uint32_t value);
uint16_t get_u16(const uint8_t *at);
uint32_t get_u32(const uint8_t *at);

#endif
