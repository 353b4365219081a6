"""Device adapters: the real wire protocols behind the ports of :mod:`.base`.

``melfa`` (MXT data link + real-time UDP), ``kuka`` (RSI), ``instrument``,
``force`` and ``switches`` (CAN through python-can), and ``simulation``, the
"simulation only" robot that needs no controller.
"""
