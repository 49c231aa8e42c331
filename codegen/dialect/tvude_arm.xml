<?xml version="1.0"?>
<!-- The tvude arm's MAVLink 2 dialect: the messages between the host and the arm's firmware.
     Source of truth for both ends: pymavlink's mavgen makes the host's module, and
     tvude's codegen makes the firmware's codec from this same file. Arrays hold up to 9 joints
     (codegen/spec.py MAX_JOINTS); entries past `n` are zero and MAVLink 2 trims the trailing
     zeros off the wire. Message ids 53700-53719 are unused by pymavlink's dialects. -->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ARM_STATE">
      <description>The firmware's state (generated for the firmware as tvude_states.py: ARM_STATE_IDLE is IDLE there).</description>
      <entry value="0" name="ARM_STATE_BOOT"><description>Starting up: no feedback yet.</description></entry>
      <entry value="1" name="ARM_STATE_IDLE"><description>Drives disabled, torques zero.</description></entry>
      <entry value="2" name="ARM_STATE_ARMED"><description>Drives enabled, holding the present position.</description></entry>
      <entry value="3" name="ARM_STATE_TRACKING"><description>Following the setpoint stream.</description></entry>
      <entry value="4" name="ARM_STATE_HOLD"><description>Holding the last good setpoint (watchdog, or a supervisor's hold).</description></entry>
      <entry value="5" name="ARM_STATE_FAULT"><description>Safe torques, latched until ARM_CMD_RESET.</description></entry>
    </enum>
    <enum name="ARM_CONTROLLER">
      <description>The torque law in use (codegen/names.py Mode).</description>
      <entry value="0" name="ARM_CONTROLLER_TVUDE"><description>UDE with the time-varying gain (eqs. 12-19).</description></entry>
      <entry value="1" name="ARM_CONTROLLER_UDE"><description>UDE with a constant gain.</description></entry>
      <entry value="2" name="ARM_CONTROLLER_PD"><description>PD with model feedforward.</description></entry>
    </enum>
    <enum name="ARM_REASON" bitmask="true">
      <description>Why the firmware is in HOLD or FAULT (latched until ARM_CMD_RESET, an arm or a disarm), and what happened this cycle (BAD_FRAME, UNKNOWN_FRAME, BAD_LINK, OVERRUN: not latched). The firmware's tvude_states.py names ARM_REASON_STOP R_STOP.</description>
      <entry value="1" name="ARM_REASON_SETPOINT_TIMEOUT"><description>No fresh setpoint within the bound.</description></entry>
      <entry value="2" name="ARM_REASON_FEEDBACK_TIMEOUT"><description>A drive's feedback missing within the bound.</description></entry>
      <entry value="4" name="ARM_REASON_DRIVE_FAULT"><description>A drive reported fault bits.</description></entry>
      <entry value="8" name="ARM_REASON_NONFINITE"><description>NaN or Inf in a setpoint, or the core flagged one.</description></entry>
      <entry value="16" name="ARM_REASON_STOP"><description>A STOP frame on a bus.</description></entry>
      <entry value="32" name="ARM_REASON_FEEDBACK_LOST"><description>Feedback missing for the longer FAULT bound while in HOLD.</description></entry>
      <entry value="64" name="ARM_REASON_ALLOC"><description>The loop tried to allocate: a firmware bug.</description></entry>
      <entry value="128" name="ARM_REASON_HOST_LOST"><description>No host HEARTBEAT within the bound.</description></entry>
      <entry value="256" name="ARM_REASON_BAD_FRAME"><description>A malformed bus frame was dropped this cycle.</description></entry>
      <entry value="512" name="ARM_REASON_UNKNOWN_FRAME"><description>A frame not of this arm was ignored this cycle.</description></entry>
      <entry value="1024" name="ARM_REASON_BAD_LINK"><description>A malformed or rejected link message was dropped this cycle.</description></entry>
      <entry value="2048" name="ARM_REASON_OVERRUN"><description>A tick was missed this cycle.</description></entry>
      <entry value="4096" name="ARM_REASON_LIMIT"><description>The firmware's own joint-limit guard acted.</description></entry>
      <entry value="8192" name="ARM_REASON_SUPERVISOR"><description>The host's supervisor asked for this state.</description></entry>
      <entry value="16384" name="ARM_REASON_ENCODER_STUCK"><description>A joint's encoder stuck (its position frozen while the joint must move): FAULT with the drives disabled.</description></entry>
    </enum>
    <enum name="MAV_CMD">
      <entry value="53750" name="ARM_CMD_SET_CONTROLLER" hasLocation="false" isDestination="false">
        <description>Select the torque law; accepted in IDLE, ARMED and HOLD.</description>
        <param index="1" label="Controller" enum="ARM_CONTROLLER">The controller.</param>
      </entry>
      <entry value="53751" name="ARM_CMD_RESET" hasLocation="false" isDestination="false">
        <description>Clear a latched FAULT and go to IDLE.</description>
      </entry>
      <entry value="53752" name="ARM_CMD_HOLD" hasLocation="false" isDestination="false">
        <description>Hold the present setpoint (the supervisor's hold); ARM resumes tracking.</description>
      </entry>
      <entry value="53753" name="ARM_CMD_COMPLIANT" hasLocation="false" isDestination="false">
        <description>Compliant reaction: the adaptive gain pinned to kappa_min, feedforward only (param1 = 1 on, 0 off).</description>
        <param index="1" label="On" minValue="0" maxValue="1" increment="1">1: compliant, 0: normal.</param>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="53700" name="ARM_SETPOINT">
      <description>One setpoint of the stream, for the cycle the firmware applies it at (host to firmware, signed).</description>
      <field type="uint64_t" name="time_usec" units="us">Trajectory time of this setpoint.</field>
      <field type="uint32_t" name="seq">Sequence number, one per control period.</field>
      <field type="uint8_t" name="n">Number of joints.</field>
      <field type="float[9]" name="q_des" units="rad">Desired joint positions (float32: 2.4e-7 rad at 3 rad, finer than any encoder; docs/link.md).</field>
      <field type="float[9]" name="qd_des" units="rad/s">Desired joint velocities.</field>
      <field type="float[9]" name="qdd_des" units="rad/s/s">Desired joint accelerations.</field>
    </message>
    <message id="53701" name="ARM_JOINT_STATE">
      <description>Measured joint state and the commanded torques of one cycle.</description>
      <field type="uint64_t" name="time_usec" units="us">Firmware time of the cycle.</field>
      <field type="uint32_t" name="cycle">Control cycle counter.</field>
      <field type="uint8_t" name="n">Number of joints.</field>
      <field type="uint32_t" name="setpoint_seq">Sequence number of the setpoint applied this cycle.</field>
      <field type="uint8_t" name="queued">Setpoints waiting in the firmware's stream buffer.</field>
      <field type="float[9]" name="q" units="rad">Measured positions.</field>
      <field type="float[9]" name="qd" units="rad/s">Estimated velocities.</field>
      <field type="float[9]" name="tau" units="N.m">Commanded joint torques.</field>
    </message>
    <message id="53702" name="ARM_ESTIMATE">
      <description>The controller's internals of one cycle: tracking error, disturbance estimate, gain.</description>
      <field type="uint32_t" name="cycle">Control cycle counter.</field>
      <field type="uint8_t" name="n">Number of joints.</field>
      <field type="float[9]" name="e" units="rad">Tracking error q - q_des.</field>
      <field type="float[9]" name="d_hat" units="N.m">Disturbance estimate (eq. 11).</field>
      <field type="float[9]" name="kappa">Adaptive gain (eq. 14).</field>
    </message>
    <message id="53703" name="ARM_STATUS">
      <description>State, reasons, loop statistics and link counters.</description>
      <field type="uint32_t" name="cycle">Control cycle counter.</field>
      <field type="uint8_t" name="state" enum="ARM_STATE">Firmware state.</field>
      <field type="uint8_t" name="controller" enum="ARM_CONTROLLER">Torque law in use.</field>
      <field type="uint16_t" name="reason" enum="ARM_REASON" display="bitmask">Latched and per-cycle reasons.</field>
      <field type="uint32_t" name="core_status">Status word of the core's step (TVUDE_* bits).</field>
      <field type="float" name="period_mean_us" units="us">Mean loop period.</field>
      <field type="float" name="jitter_us" units="us">Loop period jitter.</field>
      <field type="float" name="max_exec_us" units="us">Longest cycle execution.</field>
      <field type="uint32_t" name="overruns">Missed ticks.</field>
      <field type="uint16_t" name="rejected_unsigned">Messages refused for lack of a signature.</field>
      <field type="uint16_t" name="rejected_signature">Messages refused for a wrong signature.</field>
      <field type="uint16_t" name="rejected_replay">Messages refused for a timestamp not newer than the last.</field>
      <field type="uint16_t" name="bad_messages">Malformed link messages.</field>
      <field type="uint8_t[9]" name="drive_faults">Fault bits of each drive (the DBC's FAULT_* bits).</field>
    </message>
  </messages>
</mavlink>
