"""Hardware-in-the-loop rehearsal: a real-time target emulator and a controller node over CAN.

Before a controller goes onto the stage it is rehearsed against a stand-in for the
real-time target, over the same kind of link the real system uses. See
``hil/README.md`` for the design decisions (frame layout, scaling, CRC, watchdog).

Modules (data flows one way: signal list -> DBC -> codec -> nodes -> runs -> records):

``dbc``        per-study DBC generation (the single source of truth of the frames)
``e2e``        CRC-8H2F (AUTOSAR E2E Profile 2 polynomial) and the alive-counter check
``layout``     fast struct codec compiled from the loaded DBC, explicit counted clamping
``plant``      ``PlantStepper``: exact-ZOH Python plant, plant FMU (FMI 2/3)
``controller`` ``ControllerStep``: discrete StateSpace, generated C via ctypes, maps, stall
``target``     target emulator: tick, I/O delay (``delay_samples``), DAC/ADC, watchdog, status
``node``       controller node (python-can Listener) with its own sensor watchdog
``faults``     fault-injecting python-can bus wrapper
``vbus``       python-can ``virtual`` bus with a cheaper frame copy
``socketbus``  python-can bus over TCP on 127.0.0.1 (two OS processes)
``runner``     lock-step and wall-clock runs in one process
``remote``     runs with the controller node in its own process (socket transport)
``ctrlproc``   entry point of that process
``compiled``   the target and the controller node as a generated C program (lock-step in
               one process, bit-identical to the Python nodes; wall-clock as two UDP processes)
``record``     run directory (CAN log, signals, summary) and log replay
``reference``  frame-free closed loop with the same semantics (test oracle)
"""
