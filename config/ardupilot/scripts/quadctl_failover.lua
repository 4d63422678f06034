--[[
quadctl_failover.lua: ArduCopter's side of quadctl, for both ArduPilot profiles.

Install: copy this file to the autopilot's SD card as APM/scripts/quadctl_failover.lua
(ArduCopter SITL: ./scripts/ of its working directory), load the profile's .parm
(SCR_ENABLE 1) and reboot. `quadctl preflight` and every arm check that it runs: it
reports NAMED_VALUE_FLOAT "QCFO_VER" = VERSION once a second on every link.

What it does, every millisecond:

* The companion is system MAV_GCS_SYSID (SYSID_MYGCS before 4.7), component 191
  (MAV_COMP_ID_ONBOARD_COMPUTER). Its commands are RC_CHANNELS_OVERRIDE (passthrough:
  the paper's pulse widths on RC 9..12) and SET_ATTITUDE_TARGET (both profiles).
* The companion is "in control" while ArduPilot is armed in GUIDED_NOGPS, not in motor
  emergency stop, the commands keep coming and no failover has happened since the arm.
* Passthrough, in control: RC 8+k's pulse width goes to the output whose function is
  Motor k (SRV_Channels:set_output_pwm_chan_timeout) for HOLD_MS. ArduPilot itself
  ignores the overrides (RC_OPTIONS bit 1), so the receiver's RC 9..12 mean nothing and
  no RC failsafe is masked. The outputs stay ArduPilot's Motor1..4: they run at RC_SPEED
  (a motor rate, not SERVO_RATE's 50 Hz), stop on a disarm or an emergency stop, and
  carry ArduPilot's own mixer whenever the companion is not in control.
* The companion silent for SILENT_MS while in control (killed, frozen, its link cut):
  LAND. ArduPilot's own controllers then fly: they were flying the companion's attitude
  target all along (quadctl sends it beside the pulse widths), so the hand-over is smooth.
  Latched until the next disarm: a companion that wakes up does not take the motors back.
* Any other mode (a pilot's mode switch, ArduPilot's own failsafes): the companion's
  pulse widths are dropped at once; ArduPilot flies that mode.

Its cost on the autopilot: one short run each millisecond (SCR_DEBUG_OPTS 8 logs each
run's time and memory); quadctl's loop is 250 Hz, so it must run at least every 4 ms.
]]

local VERSION = 1
local PERIOD_MS = 1
local HOLD_MS = 100    -- a pulse width holds this long, then the output is ArduPilot's again
local SILENT_MS = 300  -- no command from the companion for this long, in control: LAND
local REPORT_MS = 1000

local MSG_RC_CHANNELS_OVERRIDE = 70
local MSG_SET_ATTITUDE_TARGET = 82
local COMPANION_COMPONENT = 191
local MODE_GUIDED_NOGPS = 20
local MODE_LAND = 9
local MOTOR1 = 33         -- SERVOn_FUNCTION of Motor1; Motor k = 32 + k
local FIRST_CHANNEL = 9   -- RC 8 + k carries motor k's pulse width
local MOTORS = 4
local PWM_MIN_US, PWM_MAX_US = 800, 2200  -- anything else is not a pulse width (65535: none)
local SEVERITY_CRITICAL, SEVERITY_INFO = 2, 6
-- mavlink_message_t as scripting hands it over (1-based offsets): checksum (bytes 1-2),
-- magic, len, incompat_flags, compat_flags, seq (3-7), sysid (8), compid (9), msgid (10-12),
-- then the payload (13 on).
local SYSID_AT, MSGID_AT, PAYLOAD_AT = 8, 10, 13
-- RC_CHANNELS_OVERRIDE's payload: chan1..8 (uint16), target system and component, then
-- chan9..18 (MAVLink 2 extensions).
local CHAN9_AT = PAYLOAD_AT + 18

mavlink:init(20, 2)
mavlink:register_rx_msgid(MSG_RC_CHANNELS_OVERRIDE)
mavlink:register_rx_msgid(MSG_SET_ATTITUDE_TARGET)

local gcs_sysid = param:get("MAV_GCS_SYSID") or param:get("SYSID_MYGCS") or 255
local outputs = {}  -- output channel (0-based) of Motor k
for k = 1, MOTORS do
  outputs[k] = SRV_Channels:find_channel(MOTOR1 + k - 1)
end

local last_command_ms = nil  -- when the companion's newest command came (ms), in control
local pwm_us = nil           -- its newest pulse widths (passthrough), not yet applied
local applied = nil          -- the pulse widths of ours on the outputs (nil: none)
local failed_over = false    -- latched until a disarm
local next_report_ms = 0

local function say(severity, text)
  gcs:send_text(severity, "quadctl: " .. text)
end

local function apply(pulses, hold_ms)
  for k = 1, MOTORS do
    if outputs[k] then
      SRV_Channels:set_output_pwm_chan_timeout(outputs[k], pulses[k], hold_ms)
    end
  end
end

-- The outputs back to ArduPilot at once (a timeout of 0 ends the override at its next
-- output; the value is the one already there, so nothing else reaches the ESCs meanwhile).
local function release()
  if applied then
    apply(applied, 0)
    applied = nil
  end
end

local function read_commands()
  local newest_ms = nil
  while true do
    local msg, _, received_ms = mavlink:receive_chan()
    if not msg then
      return newest_ms
    end
    local sysid, compid = string.unpack("<BB", msg, SYSID_AT)
    if sysid == gcs_sysid and compid == COMPANION_COMPONENT then
      local msgid = string.unpack("<I3", msg, MSGID_AT)
      if msgid == MSG_RC_CHANNELS_OVERRIDE then
        local c = { string.unpack("<I2I2I2I2", msg, CHAN9_AT + 2 * (FIRST_CHANNEL - 9)) }
        local valid = true
        for k = 1, MOTORS do
          valid = valid and c[k] >= PWM_MIN_US and c[k] <= PWM_MAX_US
        end
        if valid then
          pwm_us = c
        end
      end
      newest_ms = received_ms:toint()
    end
  end
end

local function update()
  local newest_ms = read_commands()
  local now_ms = millis():toint()  -- after the reads: no command is newer than now
  local armed = arming:is_armed()
  local in_mode = vehicle:get_mode() == MODE_GUIDED_NOGPS
  if not armed then
    if failed_over then
      say(SEVERITY_INFO, "disarmed: the companion may fly again")
    end
    failed_over, last_command_ms, pwm_us = false, nil, nil
    release()
  elseif failed_over or not in_mode or SRV_Channels:get_emergency_stop() then
    last_command_ms, pwm_us = nil, nil
    release()
  else
    if newest_ms then
      last_command_ms = newest_ms
    end
    if last_command_ms and now_ms - last_command_ms > SILENT_MS then
      failed_over = true
      release()
      vehicle:set_mode(MODE_LAND)
      say(SEVERITY_CRITICAL, string.format("companion silent %d ms: LAND",
                                           now_ms - last_command_ms))
      last_command_ms = nil
    elseif pwm_us then
      apply(pwm_us, HOLD_MS)
      applied, pwm_us = pwm_us, nil
    end
  end
  if now_ms >= next_report_ms then
    next_report_ms = now_ms + REPORT_MS
    gcs:send_named_float("QCFO_VER", VERSION)
  end
  return update, PERIOD_MS
end

for k = 1, MOTORS do
  if not outputs[k] then
    say(SEVERITY_CRITICAL, string.format("no output is Motor%d: pulse widths for it go nowhere", k))
  end
end
say(SEVERITY_INFO, string.format("failover v%d, companion %d/%d", VERSION, gcs_sysid,
                                 COMPANION_COMPONENT))
return update()
