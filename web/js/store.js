// The page's shared state: a value and the functions told when it changes. Views read, api.js writes.

export class Store {
  constructor(value) {
    this.value = value;
    this.listeners = new Set();
  }

  get() {
    return this.value;
  }

  set(value) {
    this.value = value;
    for (const listener of [...this.listeners]) listener(value);
  }

  update(fn) {
    this.set(fn(this.value));
  }

  /** Calls ``listener`` now and on every change; returns the unsubscribe function. */
  subscribe(listener, { now = true } = {}) {
    this.listeners.add(listener);
    if (now) listener(this.value);
    return () => this.listeners.delete(listener);
  }
}
