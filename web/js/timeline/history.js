// Undo and redo over whole versions of the editor's document ({task, widths}): every edit is a new version,
// so undo cannot get out of step with an edit it does not know (tasks are a few kB; 200 versions are nothing).

export class History {
  constructor(limit = 200) {
    this.limit = limit;
    this.past = [];
    this.future = [];
  }

  /** Call before an edit with the version it replaces. */
  push(version) {
    this.past.push(version);
    if (this.past.length > this.limit) this.past.shift();
    this.future = [];
  }

  /** The version to go back to from ``current``, or null. */
  undo(current) {
    if (!this.past.length) return null;
    this.future.push(current);
    return this.past.pop();
  }

  redo(current) {
    if (!this.future.length) return null;
    this.past.push(current);
    return this.future.pop();
  }

  get canUndo() {
    return this.past.length > 0;
  }

  get canRedo() {
    return this.future.length > 0;
  }
}
