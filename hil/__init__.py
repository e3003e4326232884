"""Real-time target emulator, CAN and socket transports for HIL rehearsal."""
