"""Trigger generators: the TTL pulse train that opens every shutter in the studio."""
