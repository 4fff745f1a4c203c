"""Katana 6M180 driver: cubic trajectory segments streamed to the firmware over a serial link."""
