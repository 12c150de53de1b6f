"""The USB errors a camera's transfers fail with, as the libusb backend raises them (pyusb ``USBError``s).

Shared by the fake backend and the fixture replay, so a fake fails exactly like libusb does.
"""

from __future__ import annotations

import errno

import usb.core

# libusb error codes (what the real backend puts in backend_error_code)
LIBUSB_ERROR_IO = -1
LIBUSB_ERROR_NO_DEVICE = -4
LIBUSB_ERROR_TIMEOUT = -7
LIBUSB_ERROR_PIPE = -9


def no_device_error() -> usb.core.USBError:
    return usb.core.USBError("No such device (it may have been disconnected)", LIBUSB_ERROR_NO_DEVICE, errno.ENODEV)


def timeout_error() -> usb.core.USBTimeoutError:
    return usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT, errno.ETIMEDOUT)


def pipe_error() -> usb.core.USBError:
    return usb.core.USBError("Pipe error", LIBUSB_ERROR_PIPE, errno.EPIPE)
