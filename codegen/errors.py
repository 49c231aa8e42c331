"""The errors a user of tvude sees, by kind: each a message of one line that says where and
what, and a class that says what kind of thing went wrong (what to do about it).

  TvudeError        the base: one line, control characters escaped
    ModelError      what the user gave: the robot description, the config, options, values
    LinkError       the host's connection to the arm: the MAVLink link, the watched CAN bus
    RigError        the software-in-the-loop rig and its service
    FirmwareError   building the firmware image, or the running firmware saying no
    OutputError     an output that cannot be written
    ToolchainError  a build tool missing or failing: the C compilers, pymavlink's generator

Command-line tools print any TvudeError as it is and exit non-zero, without a traceback
(`tvude`: `tvude: error: <message>`, status 2). A library caller catches the kind it can act
on, or TvudeError for all of them.
"""

import re

# control characters (a newline in a TOML key, &#10; in a URDF name) shown escaped, so that
# a message quoting what the user wrote stays one line
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


class TvudeError(Exception):
    """Something tvude cannot do, said in one line (the base of every kind below).

    The message is one line: control characters in it (a newline or a NUL quoted from what
    the user wrote) are shown escaped (``\\n``, ``\\x00``). Catch this to handle every kind.
    """

    def __init__(self, message: object = "", *args):
        text = _CONTROL.sub(lambda m: repr(m.group())[1:-1], str(message))
        super().__init__(text, *args)


class ModelError(TvudeError, ValueError):
    """Bad robot description or configuration: what the user gave is wrong.

    The URDF, the TOML config, a task, a command-line option or a value passed to the API
    (an unknown name, a number out of range, a file that cannot be read or parsed); also the
    MAVLink dialect's XML checked against codegen/names.py. The
    message is ``FILE[:LINE]: <element name='...'>: what is wrong`` where there is a file.
    What to do: correct the input the message names. A ValueError too, so that callers that
    catch ValueError keep working. The parsers (URDF, config, tasks, parameters) raise only
    this kind.
    """


class LinkError(TvudeError):
    """The host's connection to the arm failed: the MAVLink link to the firmware (no
    HEARTBEAT, no state, a command or a PARAM request not answered within the timeout, the
    transport cannot be opened, the signing key file is unreadable or malformed), or the CAN
    bus the host watches (``--can``) cannot be opened.

    Rule, link or firmware: nothing came back in time -> LinkError; an answer came back and
    it says no -> FirmwareError. What to do: check the address, the cable or network, that
    the firmware runs and that both ends have the same key; retry with a longer timeout.
    """


class RigError(TvudeError):
    """The software-in-the-loop rig or its service (``tvude sil``, ``--via sil``, ``tvude
    run --sil``) failed: the firmware process could not start, exited, or stopped answering
    the lockstep (no HELLO, no telemetry or no DONE for a cycle), or the rig's port (the
    datagram bus, the MAVLink socket it serves) cannot be opened.

    What to do: read the firmware's output that the message quotes (a crash in the
    firmware's Python shows there), free or change the port, rebuild the unix firmware.
    """


class FirmwareError(TvudeError):
    """The firmware: its image cannot be built (no MicroPython source tree, the port's make
    failed, the generated core lacks what the image freezes in, the interpreter to run is not
    built), or the running firmware answered no to what the host must have (it refused the
    controller or to arm, did not arm, did not take a gain).

    Rule, link or firmware: a refusal that came over the link (a COMMAND_ACK other than
    ACCEPTED, a PARAM echo with another value, states that come but never say ARMED) is a
    FirmwareError: the link works, the firmware decided; silence is a LinkError. What to do:
    for a build, follow the message (get the tree, read the build log it names); for a
    refusal, read the firmware's STATUSTEXT and state (a fault latched, no drive feedback yet,
    a value outside its PARAM table's range).
    """


class OutputError(TvudeError):
    """An output cannot be written where the user asked: the folder is not writable, exists
    and is not empty, is a file where a folder is needed (or a folder where a file is), the
    name has the wrong suffix, a key file to create exists already; also the build cache
    ($TVUDE_CACHE) not writable.

    Nothing half-written is left behind. What to do: give another path, empty or remove the
    one named, or fix its permissions.
    """


class ToolchainError(TvudeError):
    """A tool that builds part of tvude is missing or fails: no host C compiler (gcc, cc),
    no Cortex-M7 cross compiler (arm-none-eabi-gcc) for a firmware image, generated C that
    does not compile, a compiled library whose structure layout differs from its ctypes twin,
    a platform the plant's binary cannot be built on, pymavlink missing (or without the XML
    the dialect includes), its generator mavgen failing. The dialect's own XML being wrong
    (mavparse refuses it, an enum missing or numbered against codegen/names.py) is a
    ModelError: a description to correct.

    Its own kind, not a ModelError: the user's description is fine and changing it does not
    help; the machine lacks a tool, or tvude has a bug. What to do: install what the message
    names (apt-get install gcc; gcc-arm-none-eabi; pip install pymavlink); if the compiler is
    there and the generated code does not compile, report it with the first line shown.
    """


KINDS = (ModelError, LinkError, RigError, FirmwareError, OutputError, ToolchainError)
