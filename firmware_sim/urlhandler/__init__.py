"""pyserial URL handlers of amr-hil: ``amrsim://NAME`` (a registered lockstep board),
``simavr://NAME`` (a registered simavr board), ``faulty://?OPTIONS&url=INNER`` (a faulty line).

pyserial imports ``<package>.protocol_<scheme>`` for every package in
``serial.protocol_handler_packages`` and has no entry points for them: ``install_url_handler()``
appends this package (registering a lockstep or simavr board does it). ``base.UrlPort`` is what
the three ports share.
"""

from __future__ import annotations

import serial

from amr_hil_drivers.serial_link import AMRSIM_HANDLER_PACKAGE as URL_HANDLER_PACKAGE


def install_url_handler() -> None:
    """Let ``serial.serial_for_url("amrsim://NAME")`` find ``amr_hil_firmware_sim.urlhandler``.

    pyserial has no entry points for URL handlers: this is the one line
    ``amr_hil_drivers.serial_link.AMRSIM_HANDLER_LINE``, which a program that opens
    ``amrsim://`` without this package can run itself."""
    if URL_HANDLER_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(URL_HANDLER_PACKAGE)
