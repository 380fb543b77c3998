// Vite configuration: the build (dist/, hashed assets, no inline scripts for the server's strict
// CSP), the unit tests, and a dev/preview proxy of /api (HTTP and WebSockets) to a running
// msmr-server given by MSMR_API (default http://127.0.0.1:18080). The proxy keeps the browser's
// Host header (no changeOrigin), so the server's WebSocket Origin check sees its own host.
import { defineConfig } from 'vitest/config';

const api = process.env.MSMR_API ?? 'http://127.0.0.1:18080';
const proxy = { '/api': { target: api, ws: true, changeOrigin: false } };

/** The strict policy the server applies to the page; `vite preview` applies it too, so the
 * built page is tested under it (the dev server injects styles and cannot run under it). */
export const CSP =
  "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; " +
  "object-src 'none'; base-uri 'none'; frame-ancestors 'none'; form-action 'self'";

export default defineConfig({
  base: '/',
  build: {
    outDir: 'dist',
    assetsDir: 'assets',
    target: 'es2022',
    sourcemap: false,
    // The server's CSP forbids inline scripts and data: URLs need not be allowed either.
    assetsInlineLimit: 0,
    modulePreload: { polyfill: false },
    reportCompressedSize: true,
  },
  server: { host: '127.0.0.1', port: 5173, proxy },
  preview: { host: '127.0.0.1', port: 4173, proxy, headers: { 'Content-Security-Policy': CSP } },
  test: {
    include: ['tests/**/*.test.ts'],
    environment: 'node',
  },
});
