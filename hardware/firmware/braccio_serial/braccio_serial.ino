// braccio_serial: the Arduino sketch robozoo's Braccio driver (hardware/braccio.py) speaks to.
// One ASCII line each way, '\n'-terminated, 115200 baud:
//   M <base> <shoulder> <elbow> <wrist> <roll> <gripper> <step_delay_ms>  -> OK <six angles> | ERR <reason>
//   R                                                                     -> A <six angles>
//   READY is sent once after reset (opening the port resets an Uno).
// Limits are the Braccio library's: base 0-180, shoulder 15-165, elbow/wrist/roll 0-180,
// gripper 10-73 degrees; step delay 10-30 ms per degree. Out-of-range moves are refused, not clamped.
#include <Braccio.h>
#include <Servo.h>

Servo base, shoulder, elbow, wrist_rot, wrist_ver, gripper;
const int LO[6] = {0, 15, 0, 0, 0, 10};
const int HI[6] = {180, 165, 180, 180, 180, 73};
int angles[6] = {90, 90, 90, 90, 90, 73};
char line[96];
int len = 0;

void reply(const char *tag) {
  Serial.print(tag);
  for (int i = 0; i < 6; i++) { Serial.print(' '); Serial.print(angles[i]); }
  Serial.print('\n');
}

void handle(char *s) {
  if (s[0] == 'R' && s[1] == 0) { reply("A"); return; }
  int v[7];
  if (s[0] != 'M' || sscanf(s + 1, "%d %d %d %d %d %d %d", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6]) != 7) {
    Serial.print("ERR malformed: expected 'M <6 angles> <step_delay>' or 'R'\n");
    return;
  }
  for (int i = 0; i < 6; i++) {
    if (v[i] < LO[i] || v[i] > HI[i]) { Serial.print("ERR out of range\n"); return; }
  }
  if (v[6] < 10 || v[6] > 30) { Serial.print("ERR out of range: step_delay\n"); return; }
  // Braccio.ServoMovement steps every servo one degree per step_delay ms until all arrive
  Braccio.ServoMovement(v[6], v[0], v[1], v[2], v[3], v[4], v[5]);
  for (int i = 0; i < 6; i++) angles[i] = v[i];
  reply("OK");
}

void setup() {
  Serial.begin(115200);
  Braccio.begin();
  Braccio.ServoMovement(20, angles[0], angles[1], angles[2], angles[3], angles[4], angles[5]);
  Serial.print("READY\n");
}

void loop() {
  while (Serial.available()) {
    char c = Serial.read();
    if (c == '\n') { line[len] = 0; handle(line); len = 0; }
    else if (c != '\r' && len < (int)sizeof(line) - 1) line[len++] = c;
  }
}
