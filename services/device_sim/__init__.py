"""The simulated cell: device simulators that speak the real wire protocols (thesis 2.2-2.8, 3.1).

No hardware is attached to a development machine, so every device of a cell
has a simulator here that behaves like the machine, failures included, and
that the gateway drives over the same sockets and CAN frames it would use in
the lab: MELFA controllers (:mod:`.melfa`: TCP data link + UDP MXT real time),
KUKA controllers (:mod:`.kuka`: RSI), the instrument drives (:mod:`.drives`)
and GSV strain-gauge amplifiers (:mod:`.amplifier`) on CAN, the foot switches
(:mod:`.switches`) and the world model (:mod:`.world`) that turns instrument
poses into tissue-contact and thread forces. :mod:`.host` runs them all in one
process, :mod:`.api` is its control API; ``aramis sim`` starts it alone and
``aramis up`` with the rest of the system.
"""
