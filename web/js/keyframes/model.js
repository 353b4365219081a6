// The key-frame editor's pure functions: times on the 10 ms grid, the order of a track, what a key-frame shows,
// and the fix a violation's needed duration asks for (thesis 3.4.4). No DOM, no requests.

/** The grid key-frame times snap to when dragged, s. */
export const SNAP = 0.01;
/** The fields of a key-frame per interpolation mode, as the table shows them (services/planner/schemas.py). */
export const TCB_FIELDS = ["tension", "continuity", "bias"];
export const STOP_FIELDS = ["ease_in", "ease_out", "steepness"];

/** ``t`` on the 10 ms grid (rounded to whole ms, so 0.1 + 0.2 reads 0.3). */
export function snap(t) {
  return Math.round(Math.round(t / SNAP) * SNAP * 1000) / 1000;
}

/**
 * The time key-frame ``index`` of ``keyframes`` may take when dragged to ``t``: on the grid, not before 0, and
 * at least one grid step after the key-frame before it and before the one after it, so that the track keeps
 * its order (a drag never swaps two key-frames; re-ordering is an edit of the time field).
 */
export function dragTime(keyframes, index, t) {
  let lo = 0;
  let hi = Infinity;
  if (index > 0) lo = snap(keyframes[index - 1].time + SNAP);
  if (index < keyframes.length - 1) hi = snap(keyframes[index + 1].time - SNAP);
  return Math.min(Math.max(snap(t), lo), hi);
}

/** The end of the trajectory: its latest key-frame, s. */
export function duration(traj) {
  let end = 0;
  for (const track of traj.tracks) for (const k of track.keyframes) end = Math.max(end, k.time);
  return end;
}

/** A key-frame inserted by its time (the store's order); a key-frame at the same time replaces none: an error. */
export function insertSorted(keyframes, kf) {
  if (keyframes.some((k) => Math.abs(k.time - kf.time) < 1e-9)) {
    throw new Error(`the track has a key-frame at ${kf.time} s already`);
  }
  return [...keyframes, kf].sort((a, b) => a.time - b.time);
}

const mm = (v) => (v * 1000).toFixed(1);
const deg = (v) => ((v * 180) / Math.PI).toFixed(1);

/** The key-frame's kind and a short summary of where it is: the tip in mm or the joints in degrees. */
export function summary(kf) {
  if (kf.pose) return { kind: "pose", text: `tip ${kf.pose.position.map(mm).join(", ")} mm` };
  return { kind: "joints", text: `q ${kf.joints.map(deg).join(", ")}°${kf.instrument ? ` · inst ${kf.instrument.map(deg).join(", ")}°` : ""}` };
}

/** The jaw of a key-frame, rad: a pose's ``jaw`` or the 4th instrument joint. */
export function jawOf(kf) {
  if (kf.pose) return kf.jaw ?? null;
  return kf.instrument ? kf.instrument[3] : null;
}

/**
 * The tracks with a violation's segment given its needed duration: the key-frames of the violation's arm from
 * the segment's end on shifted later by what the segment lacks, rounded up to the grid (at least one step, so a
 * click always changes something). Answers {tracks, shift}; null when the violation names no needed duration
 * or a segment the track does not have.
 */
export function applyNeededDuration(tracks, violation) {
  if (violation.needed_duration == null) return null;
  const ti = tracks.findIndex((t) => t.arm === violation.arm);
  if (ti < 0) return null;
  const [a, b] = violation.segment;
  const kfs = tracks[ti].keyframes;
  if (!kfs[a] || !kfs[b]) return null;
  const lacking = violation.needed_duration - (kfs[b].time - kfs[a].time);
  const shift = Math.max(SNAP, Math.ceil((lacking - 1e-9) / SNAP) * SNAP);
  const moved = kfs.map((k, j) => (j >= b ? { ...k, time: snap(k.time + shift) } : k));
  return { tracks: tracks.map((t, j) => (j === ti ? { ...t, keyframes: moved } : t)), shift: snap(shift) };
}

/** The index of the preview time nearest ``t`` (the preview times are sorted). */
export function nearestIndex(times, t) {
  let lo = 0;
  let hi = times.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (times[mid] <= t) lo = mid;
    else hi = mid;
  }
  return Math.abs(times[hi] - t) < Math.abs(times[lo] - t) ? hi : lo;
}
