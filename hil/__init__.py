"""Hardware-in-the-loop rehearsal: a real-time target emulator and a controller node over CAN.

Before a controller goes onto the stage it is rehearsed against a stand-in for the real-time
target over the same kind of link. Data flows one way: signal list -> DBC (:mod:`.dbc`,
:mod:`.e2e`) -> codec (:mod:`.layout`) -> nodes (:mod:`.plant`, :mod:`.controller`,
:mod:`.target`, :mod:`.node`, or :mod:`.compiled` in C) -> transports and runs
(:mod:`.vbus`, :mod:`.socketbus`, :mod:`.faults`, :mod:`.runner`, :mod:`.remote`,
:mod:`.ctrlproc`) -> records (:mod:`.record`), with :mod:`.reference` as the frame-free test
oracle. ``hil/README.md`` gives the design decisions (frame layout, scaling, CRC, watchdog).
"""
