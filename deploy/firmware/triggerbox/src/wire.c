#include "wire.h"

#include <string.h>
#include <util/crc16.h>

#include "uart.h"

static uint16_t crc16_ccitt_false(const uint8_t *data, uint8_t length)
{
	uint16_t crc = 0xFFFF; /* _crc_xmodem_update is poly 0x1021 unreflected: CCITT-FALSE */
	while (length--)
		crc = _crc_xmodem_update(crc, *data++);
	return crc;
}

/* COBS decoding may run in place: the output never overtakes the input. */
static int16_t cobs_decode(uint8_t *data, uint8_t length)
{
	uint8_t in = 0, out = 0;
	while (in < length) {
		uint8_t code = data[in];
		if (code == 0 || (uint16_t)in + code > length)
			return -1;
		in++;
		for (uint8_t i = 1; i < code; i++) {
			if (data[in] == 0)
				return -1;
			data[out++] = data[in++];
		}
		if (code != 0xFF && in < length)
			data[out++] = 0;
	}
	return out;
}

int8_t frame_decode(uint8_t *encoded, uint8_t length, struct frame *out)
{
	int16_t size = cobs_decode(encoded, length);
	if (size < HEADER_SIZE + 2 || size > MAX_FRAME)
		return -1;
	uint16_t sent = get_u16(encoded + size - 2);
	if (sent != crc16_ccitt_false(encoded, size - 2))
		return -2;
	if (encoded[3] != size - HEADER_SIZE - 2)
		return -3;
	out->version = encoded[0];
	out->type = encoded[1];
	out->seq = encoded[2];
	out->length = encoded[3];
	memcpy(out->payload, encoded + HEADER_SIZE, out->length);
	return 0;
}

void frame_send(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t length)
{
	uint8_t raw[MAX_FRAME];
	uint8_t encoded[MAX_ENCODED + 1];
	raw[0] = PROTOCOL_VERSION;
	raw[1] = type;
	raw[2] = seq;
	raw[3] = length;
	memcpy(raw + HEADER_SIZE, payload, length);
	uint8_t size = HEADER_SIZE + length;
	put_u16(raw + size, crc16_ccitt_false(raw, size));
	size += 2;

	/* COBS: each code byte counts the non-zero bytes up to the next zero, plus one. */
	uint8_t code_at = 0, out = 1, code = 1;
	for (uint8_t in = 0; in < size; in++) {
		if (raw[in] == 0) {
			encoded[code_at] = code;
			code_at = out++;
			code = 1;
			continue;
		}
		encoded[out++] = raw[in];
		if (++code == 0xFF) {
			encoded[code_at] = code;
			code_at = out++;
			code = 1;
		}
	}
	encoded[code_at] = code;
	encoded[out++] = 0;
	uart_write(encoded, out);
}

void put_u16(uint8_t *at, uint16_t value)
{
	at[0] = value;
	at[1] = value >> 8;
}

void put_u32(uint8_t *at, uint32_t value)
{
	for (uint8_t i = 0; i < 4; i++, value >>= 8)
		at[i] = value;
}

uint16_t get_u16(const uint8_t *at)
{
	return at[0] | ((uint16_t)at[1] << 8);
}

uint32_t get_u32(const uint8_t *at)
{
	return at[0] | ((uint32_t)at[1] << 8) | ((uint32_t)at[2] << 16) | ((uint32_t)at[3] << 24);
}
