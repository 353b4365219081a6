// The choices of the "Current Activity" box (thesis 3.4.1: "different choices of comments, which will be
// mapped to an integer"). The codes are what the annotations store; keep them stable, add new ones at the end.
export const ACTIVITIES = [
  { code: 0, label: "idle" },
  { code: 1, label: "approach the situs" },
  { code: 2, label: "grasp the needle" },
  { code: 3, label: "pierce the tissue" },
  { code: 4, label: "wind the thread" },
  { code: 5, label: "grasp the thread end" },
  { code: 6, label: "tighten the knot" },
  { code: 7, label: "cut the thread" },
  { code: 8, label: "retract" },
  { code: 9, label: "calibration" },
  { code: 99, label: "other" },
];

export const labelOf = (code) => ACTIVITIES.find((a) => a.code === code)?.label ?? `activity ${code}`;
