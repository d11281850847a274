// Decodes frame images off the main thread: createImageBitmap in a worker returns a bitmap that
// is transferred (not copied) back for drawing.
interface DecodeRequest { ticket: number; codec: string; bytes: ArrayBuffer; }

const scope = self as unknown as {
  onmessage: ((event: MessageEvent<DecodeRequest>) => void) | null;
  postMessage(message: unknown, transfer: Transferable[]): void;
};

scope.onmessage = async (event) => {
  const { ticket, codec, bytes } = event.data;
  try {
    const bitmap = await createImageBitmap(new Blob([bytes], { type: `image/${codec}` }));
    scope.postMessage({ ticket, bitmap }, [bitmap]);
  } catch (e) {
    scope.postMessage({ ticket, error: String((e as Error)?.message ?? e) }, []);
  }
};
